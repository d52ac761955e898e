"""Example 2: the digital twin, driven only through its cards, as a controller would.

The twin starts at rest with brakes engaged, amplifiers off and the DAC at
0 V. Enabling takes three deliberate steps: toggle the watchdog (which closes
the watchdog relay), release the brakes, enable the amplifiers. Then a
constant voltage drives the central leg out for 0.2 s, and the counter card
reports how far it went.

Run: .venv/bin/python examples/02_twin_through_the_cards.py
"""

import numpy as np

from rehabpm.robot import Robot
from rehabpm.twin import Twin

PERIOD_S = 0.001


def main() -> None:
    robot = Robot.load("upv_lab_config1")
    twin = Twin(robot, seed=0)
    print("power-up:", twin.dio.read(), "counts", twin.encoder.read())

    twin.dio.write(watchdog=True)  # closes the watchdog relay
    twin.dio.write(brake_release=True, amplifier_enable=True)
    codes = twin.dac.write(np.array([0.0, 0.0, 0.0, 1.5]))  # volts, per channel
    print("DAC codes:", codes)

    q_start = twin.state().q
    for k in range(200):  # 0.2 s of 1 ms periods; the watchdog toggles every period
        twin.dio.write(watchdog=k % 2 == 1)
        twin.advance(PERIOD_S)

    counts = twin.encoder.read().astype(np.int64)
    counts = (counts + 2**31) % 2**32 - 2**31  # the 32-bit counter, as signed
    metres_per_count = 1.0 / (robot.drives.motor_rad_per_m * robot.cards.counts_per_motor_rad)
    s = twin.state()
    print(
        "counts:",
        counts,
        "-> q - q_start from counts (mm):",
        (counts * metres_per_count * 1e3).round(3),
    )
    print("true q - q_start (mm):", ((s.q - q_start) * 1e3).round(3))
    print(
        f"motor currents (A): {s.motor_current_a.round(3)}, closure error {s.closure_error_m:.1e} m"
    )
    assert np.all(np.abs(counts * metres_per_count - (s.q - q_start)) <= metres_per_count)
    assert s.q[3] > q_start[3] + 1e-3, "the central leg must have extended"

    # Stop toggling: the watchdog relay drops the drives and the brakes engage.
    twin.advance(robot.cards.watchdog_timeout_s + 0.01)
    s = twin.state()
    print("after the watchdog timeout:", twin.dio.read(), "brakes engaged:", s.brakes_engaged)
    assert not s.amplifier_enabled and s.brakes_engaged.all()


if __name__ == "__main__":
    main()
