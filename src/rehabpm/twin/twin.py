"""The digital twin: the MuJoCo model, its drives and the cards the controller sees.

The controller's only way in is the cards: ``twin.encoder`` (counts),
``twin.dac`` (volts in, 12-bit codes held), ``twin.dio`` (brake release,
amplifier enable, watchdog; emergency-stop input). ``twin.state()`` is the
truth, for tests, recordings and reports, never for the controller.

One physics step (``TwinOptions.physics_step_s``):

1. the amplifier turns the held DAC voltages into bridge voltages (zero
   unless the amplifier is enabled and the watchdog relay is closed);
2. the motor currents advance exactly over the step (:mod:`.drives`) and the
   drive forces ``eta G k_t i`` go to MuJoCo's actuators;
3. MuJoCo steps the multibody model (implicit-in-velocity integrator, the
   loops closed by ``connect`` constraints);
4. each brake holds or slips: an engaged brake locks its joint with a joint
   equality while the force it transmits stays below its holding force;
   above it the lock opens and the brake acts as dry friction of that force
   until the joint stops, where it locks again.

With a patient (``Twin(robot, patient=...)``) the leg is strapped to the
footplate (:mod:`rehabpm.description.mjcf`); before each MuJoCo step the leg's
non-linear joint torques (end stops, spasticity, voluntary effort:
:meth:`rehabpm.patient.Patient.nonlinear_torques_one`) go to its joints; the
linear stiffness and damping are MuJoCo's own. Without a patient the loop is
what it was.

The simulated cards are in :mod:`.cards`, fault injection in :mod:`.faults`.
Of the simulation only :mod:`.physics` calls MuJoCo (:mod:`.render` makes the
pictures); this module's step loop reads and writes MuJoCo's data only at the
indices :class:`~.physics.Physics` found.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rehabpm.description.mjcf import ModelOptions, build_mjcf
from rehabpm.hardware.cards import CardError, wrap_count_one
from rehabpm.kinematics import inverse_full
from rehabpm.kinematics.limbs import JointCoordinates, spherical_angles
from rehabpm.patient.leg import FootPlacement, Seat, leg_angles
from rehabpm.patient.model import Patient
from rehabpm.robot import Robot
from rehabpm.twin.cards import (
    Board,
    SimulatedCurrentSense,
    SimulatedDac,
    SimulatedDigitalIO,
    SimulatedEncoder,
    SimulatedForceSensor,
)
from rehabpm.twin.drives import (
    EnabledDrives,
    bridge_voltage_one,
)
from rehabpm.twin.faults import TwinFaults
from rehabpm.twin.physics import N_AXES, N_UPS, Physics

__all__ = ["Twin", "TwinOptions", "TwinState"]

_NOTHING_FROZEN = [None] * N_AXES

STICK_SPEED_M_S = 1e-4
"""A slipping brake locks again once its joint is slower than this."""

_ALL_HELD = (False,) * N_AXES
"""No brake released: what the brakes do without relay or power."""


@dataclass(frozen=True)
class TwinOptions:
    """Settings of the twin that are not properties of the robot.

    Attributes:
        physics_step_s: MuJoCo step; control periods must be multiples of it.
        encoder_noise_counts: standard deviation of a zero-mean count error
            added at each read (0: off). Rounded to whole counts.
        output_delay_s: transport delay between a DAC write and the amplifier
            input, a multiple of the step (0: off).
        friction_variation: relative standard deviation of each axis's
            friction, drawn at every ``reset`` (0: off).
        model: numerical settings of the generated MJCF.
    """

    physics_step_s: float = 1e-3
    encoder_noise_counts: float = 0.0
    output_delay_s: float = 0.0
    friction_variation: float = 0.0
    model: ModelOptions = field(default_factory=ModelOptions)

    def __post_init__(self) -> None:
        for name in ("physics_step_s",):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"TwinOptions.{name}: expected a positive time, got {value}")
        for name in ("encoder_noise_counts", "output_delay_s", "friction_variation"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"TwinOptions.{name}: expected a value >= 0, got {value}")
        _steps(self.output_delay_s, self.physics_step_s, "TwinOptions.output_delay_s")


def _steps(duration_s: float, step_s: float, what: str) -> int:
    """``duration_s`` in whole physics steps; raises if it is not a multiple."""
    if not math.isfinite(duration_s) or duration_s < 0.0:
        raise ValueError(f"{what}: expected a finite duration >= 0 s, got {duration_s}")
    n = round(duration_s / step_s)
    if abs(n * step_s - duration_s) > 1e-9 * max(1.0, duration_s):
        raise ValueError(f"{what}: {duration_s} s is not a multiple of the physics step {step_s} s")
    return n


@dataclass(frozen=True)
class TwinState:
    """The twin's true state (not what the controller sees).

    Attributes:
        time_s: simulated time since ``reset``.
        q: ``(4,)`` actuated joint lengths ``(q13, q23, q33, q42)``, m.
        q_dot: ``(4,)`` their rates, m/s.
        pose: ``(4,)`` platform pose ``(x, z, pitch, yaw)`` from the platform body, m, rad.
        platform_off_plane: ``(y_m, roll-like tilt rad)`` of the platform out of its
            4-DoF subspace (0 for a rigid mechanism; the closure's softness shows here).
        passive: every joint coordinate of every limb (DH tables 1 and 2).
        motor_current_a: ``(4,)`` A.
        actuator_force_n: ``(4,)`` force each drive (motor, screw friction,
            brake) exerts on its prismatic joint, N, positive extending.
        brakes_engaged: ``(4,)`` bool; ``brakes_locked`` ``(4,)``: engaged and not slipping.
        amplifier_enabled: the bridges are switching (enable written and watchdog relay closed).
        closure_error_m: largest distance between a UPS rod tip and its platform point, m.
        leg_angles: ``(4,)`` the leg's joint angles (LEG_JOINT_NAMES), rad; ``None``
            without a patient.
        leg_rates: ``(4,)`` their rates, rad/s; ``None`` without a patient.
        knee_load: ``(6,)`` the wrench the thigh exerts on the shank at the knee joint
            centre, in the shank frame (KNEE_LOAD_FRAME), N and N m; ``None`` without a
            patient.
        foot_wrench_f: ``(6,)`` the wrench the footplate (strap) exerts on the foot, in
            ``{f}``, moment about the ankle joint centre where the footplate holds it
            (FootPlacement; the strap's give moves the foot's own by a few mm);
            ``None`` without a patient.
    """

    time_s: float
    q: np.ndarray
    q_dot: np.ndarray
    pose: np.ndarray
    platform_off_plane: tuple[float, float]
    passive: JointCoordinates
    motor_current_a: np.ndarray
    actuator_force_n: np.ndarray
    brakes_engaged: np.ndarray
    brakes_locked: np.ndarray
    amplifier_enabled: bool
    closure_error_m: float
    leg_angles: np.ndarray | None = None
    leg_rates: np.ndarray | None = None
    knee_load: np.ndarray | None = None
    foot_wrench_f: np.ndarray | None = None


@dataclass(frozen=True)
class _LoopConstants:
    """Per-axis constants of the step loop as tuples of plain numbers."""

    dofs: tuple[int, ...]
    qpos: tuple[int, ...]
    actuators: tuple[int, ...]
    drives: EnabledDrives
    """The drives' constants (transmission, force per ampere, current limit, electrics)."""
    holding_n: tuple[float, ...]
    watchdog_timeout_s: float
    amplifier: object

    @classmethod
    def of(cls, robot: Robot, physics: Physics, step_s: float) -> _LoopConstants:
        return cls(
            dofs=tuple(int(v) for v in physics.slide_dof),
            qpos=tuple(int(v) for v in physics.slide_qpos),
            actuators=tuple(int(v) for v in physics.actuators),
            drives=EnabledDrives.of(robot.drives, robot.amplifier, step_s),
            holding_n=tuple(float(v) for v in robot.drives.brake_holding_force_n),
            watchdog_timeout_s=robot.cards.watchdog_timeout_s,
            amplifier=robot.amplifier,
        )


class Twin:
    """The robot on this machine: MuJoCo multibody model, drives and simulated cards.

    Args:
        robot: the robot description (``Robot.load("robots/paper.toml")``).
        seed: seeds the optional noise and friction variation; the same seed
            and inputs give a bit-identical state trajectory.
        options: twin settings (:class:`TwinOptions`).
        patient: a leg strapped to the footplate (needs the robot's ``[force_sensor]``).
        seat, placement: where it sits and how the foot is strapped (default
            :meth:`Seat.default_for`, :meth:`FootPlacement.default_for`).

    After construction the twin is at the robot's home pose, as after ``reset``.
    ``twin.force_sensor`` is the simulated force/torque sensor when the model has
    the footplate (``TwinOptions.model.footplate`` or a patient), else ``None``.
    """

    def __init__(
        self,
        robot: Robot,
        seed: int = 0,
        options: TwinOptions | None = None,
        patient: Patient | None = None,
        seat: Seat | None = None,
        placement: FootPlacement | None = None,
    ) -> None:
        self.robot = robot
        self.options = options or TwinOptions()
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        model_options = ModelOptions(
            **{**self.options.model.__dict__, "timestep_s": self.options.physics_step_s}
        )
        self.patient = patient
        if patient is not None:
            placement = placement or FootPlacement.default_for(patient, robot)
            seat = seat or Seat.default_for(patient, robot, placement)
        self.seat, self.placement = seat, placement
        self.mjcf = build_mjcf(
            robot, model_options, patient=patient, seat=seat, placement=placement
        )
        self._physics = Physics.from_mjcf(self.mjcf)
        drives = robot.drives
        self._motor_rad_per_m = drives.motor_rad_per_m.copy()
        self._speeds = [0.0] * N_AXES  # scratch of the step loop
        self._forces = [0.0] * N_AXES
        counts_per_m = self._motor_rad_per_m * robot.cards.counts_per_motor_rad
        self._counts_per_m_list = counts_per_m.tolist()
        self._index_angle = robot.cards.index_angle_rad.tolist()
        self._count_modulus = 1 << robot.cards.counter_bits  # the counters wrap there
        self._friction_n = self._physics.default_frictionloss.copy()
        # State of the step loop as plain floats and ints: per-call numpy
        # overhead on 4-element arrays exceeds the arithmetic (benchmarks/bench_twin.py).
        self._current = [0.0] * N_AXES
        self._loop = _LoopConstants.of(robot, self._physics, self.options.physics_step_s)
        self._engaged = np.ones(N_AXES, dtype=bool)
        self._locked = np.zeros(N_AXES, dtype=bool)
        self._lock_forces_n = [0.0] * N_AXES  # filled by the slip check, every step
        self._relock_armed = np.zeros(N_AXES, dtype=bool)
        self._any_engaged = True
        self._brakes_applied = _ALL_HELD
        self._holding_n = list(self._loop.holding_n)  # a fault may weaken a brake
        self._n_locked = 0
        self._last_duration = (math.nan, 0)
        self._board = Board(
            _steps(self.options.output_delay_s, self.options.physics_step_s, "output_delay_s")
        )
        self.faults = TwinFaults(self)
        self.encoder = SimulatedEncoder(self)
        self.current_sense = SimulatedCurrentSense(self)
        self.dac = SimulatedDac(self)
        self.dio = SimulatedDigitalIO(self)
        # The sensor's anti-aliasing: the sum of MuJoCo's reading at every physics step since
        # the sensor's last sample (a real one averages its fast internal samples).
        self._ft_sum = [0.0] * 6
        self._ft_steps = 0
        self.force_sensor = SimulatedForceSensor(self) if self._physics.has_footplate else None
        self._leg_step = self._make_leg_step() if patient is not None else None
        self.reset(robot.geometry.home_pose)

    # -- lifecycle --------------------------------------------------------- #

    def reset(self, pose: object) -> None:
        """Put the robot at rest at ``pose`` ``(x, z, pitch, yaw)``, as after power-up.

        Brakes engaged (locked where they are), amplifiers off, DAC at 0 V,
        counters at 0, no index latched, watchdog relay open.

        With a patient the leg is at the angles that match ``pose``
        (:func:`rehabpm.patient.leg_angles`), at rest.

        Raises:
            rehabpm.kinematics.UnreachableError: the pose is outside the limits.
            rehabpm.kinematics.InvalidInputError: the pose is not 4 finite numbers.
            rehabpm.patient.LegUnreachableError: the leg cannot reach the pose.
        """
        joints = inverse_full(self.robot.geometry, pose)
        p = self._physics
        if self.patient is not None:
            angles = leg_angles(self.patient, self.seat, self.placement, self.robot, pose)
        p.set_joints(joints)
        if self.patient is not None:
            p.set_leg(angles.tolist())
        if self.force_sensor is not None:
            self._ft_sum[:] = [0.0] * 6
            self._ft_steps = 0
            self.force_sensor.reset()
        self.faults.clear()
        self._current[:] = [0.0] * N_AXES
        self._board.__init__(self._board.n_delay)
        self.dac.write(np.zeros(N_AXES))
        if self.options.friction_variation > 0.0:
            scale = 1.0 + self.options.friction_variation * self._rng.standard_normal(N_AXES)
            self._friction_n = np.maximum(p.default_frictionloss * scale, 0.0)
        else:
            self._friction_n = p.default_frictionloss.copy()
        self._engaged[:] = True
        self._any_engaged = True
        self._brakes_applied = _ALL_HELD
        self._holding_n = list(self._loop.holding_n)
        self._locked[:] = False
        self._n_locked = 0
        q = p.q().copy()
        for k in range(N_AXES):
            self._lock(k, q[k])
        self._q0_list = q.tolist()
        p.forward()

    def advance(self, duration_s: float) -> None:
        """Simulate ``duration_s`` (a multiple of the physics step) with the cards as they are."""
        n = self._steps_of(duration_s)
        p = self._physics
        d = p.data
        board = self._board
        c = self._loop
        current = self._current
        qvel = d.qvel
        ctrl = d.ctrl
        q_before = self._q_list()
        drives, speeds, forces = c.drives, self._speeds, self._forces
        leg_step = self._leg_step
        ft = self._physics.has_footplate
        if ft:
            sensordata = d.sensordata
            ft_slots = (*range(p.ft_force_adr, p.ft_force_adr + 3),
                        *range(p.ft_torque_adr, p.ft_torque_adr + 3))  # fmt: skip
            ft_sum = self._ft_sum
        drive_off = False
        for _ in range(n):
            if (
                board.relay_ok
                and d.time - board.last_watchdog_change_s > c.watchdog_timeout_s
                and not self.faults.relay_welded
            ):
                board.relay_ok = False
            enabled = board.relay_ok and board.amplifier_enable and self.faults.powered
            runaway = self.faults.runaway_volts if enabled else None
            volts = board.volts_list
            if board.n_delay:
                head = board.delay_head
                volts, board.delay_line[head] = board.delay_line[head], volts
                board.delay_head = (head + 1) % board.n_delay
            if runaway is not None:
                # A failed bridge drives its motor whatever the command (and the enable).
                for k in range(N_AXES):
                    u = (
                        runaway[k]
                        if runaway[k] is not None
                        else (bridge_voltage_one(volts[k], c.amplifier) if enabled else None)
                    )
                    if u is None:
                        current[k] = 0.0
                    else:
                        w = qvel[c.dofs[k]] * drives.motor_rad_per_m[k]
                        current[k] = drives.electrical.step_one(current[k], u, w, drives.limit_a)
                    ctrl[c.actuators[k]] = current[k] * drives.force_per_amp[k]
                drive_off = False
            elif enabled:
                dofs, actuators = c.dofs, c.actuators
                for k in range(N_AXES):
                    speeds[k] = qvel[dofs[k]]
                drives.step(current, volts, speeds, forces)
                for k in range(N_AXES):
                    ctrl[actuators[k]] = forces[k]
                drive_off = False
            elif not drive_off:
                # Bridge open: no current can flow.
                for k in range(N_AXES):
                    current[k] = 0.0
                    ctrl[c.actuators[k]] = 0.0
                drive_off = True
            if leg_step is not None:
                leg_step()
            p.step()
            if ft:
                for i in range(6):
                    ft_sum[i] += sensordata[ft_slots[i]]
                self._ft_steps += 1
            self._update_brakes(board.relay_ok and self.faults.powered)
        self._latch_index(q_before, self._q_list())

    def _steps_of(self, duration_s: float) -> int:
        if duration_s != self._last_duration[0]:
            self._last_duration = (
                duration_s, _steps(duration_s, self.options.physics_step_s, "Twin.advance")
            )  # fmt: skip
        return self._last_duration[1]

    def _make_leg_step(self):
        """The per-step leg torques: the patient's non-linear joint torques into
        ``qfrc_applied`` at the leg's dofs (plain floats, bound once)."""
        p = self._physics
        d = p.data
        qpos, qvel, qfrc = d.qpos, d.qvel, d.qfrc_applied
        qi, di = p.leg_qpos, p.leg_dof
        nonlinear = self.patient.nonlinear_torques_one
        angles, rates, torques = [0.0] * 4, [0.0] * 4, [0.0] * 4
        pairs = tuple(zip(range(4), qi, di, strict=True))

        def leg_step() -> None:
            for j, iq, iv in pairs:
                angles[j] = float(qpos[iq])
                rates[j] = float(qvel[iv])
            nonlinear(angles, rates, d.time, torques)
            for j, _, iv in pairs:
                qfrc[iv] = torques[j]

        return leg_step

    # -- brakes ------------------------------------------------------------ #

    def _lock(self, axis: int, at_m: float) -> None:
        self._physics.lock(axis, at_m)
        self._locked[axis] = True
        self._n_locked += 1
        self._friction_n_now(axis, 0.0)

    def _unlock(self, axis: int) -> None:
        self._physics.unlock(axis)
        self._locked[axis] = False
        self._n_locked -= 1

    def _friction_n_now(self, axis: int, value: float) -> None:
        self._physics.model.dof_frictionloss[self._loop.dofs[axis]] = value

    def _update_brakes(self, enabled: bool) -> None:
        """Each axis's brake as the board says (all engaged without relay and power):
        a brake that engages grips and its joint slips until it stops; an engaged
        brake slips again when the force on it exceeds its holding force."""
        c = self._loop
        wanted = self._board.brake_release if enabled else _ALL_HELD
        stuck = self.faults.stuck_brakes
        if stuck:
            wanted = tuple(w and k not in stuck for k, w in enumerate(wanted))
        if wanted != self._brakes_applied:
            self._brakes_applied = wanted
            for k in range(N_AXES):
                if wanted[k]:
                    if self._engaged[k]:
                        if self._locked[k]:
                            self._unlock(k)
                        self._friction_n_now(k, self._friction_n[k])
                        self._engaged[k] = False
                elif not self._engaged[k]:
                    # Just engaged: the brake grips; it slips until its joint stops.
                    self._engaged[k] = True
                    self._relock_armed[k] = True
                    self._friction_n_now(k, self._friction_n[k] + self._holding_n[k])
            self._any_engaged = not all(wanted)
        if not self._any_engaged:
            return
        if self._n_locked:
            forces = self._physics.lock_forces(self._locked, out=self._lock_forces_n)
            for k in range(N_AXES):
                if not self._locked[k]:
                    continue
                force = forces[k]
                holding = self._holding_n[k]
                if force > holding or force < -holding:
                    self._unlock(k)
                    self._relock_armed[k] = False  # until the joint has moved
                    self._friction_n_now(k, self._friction_n[k] + holding)
        if self._n_locked < N_AXES:
            d = self._physics.data
            for k in range(N_AXES):
                if self._locked[k] or not self._engaged[k]:
                    continue
                v = d.qvel[c.dofs[k]]
                if v >= STICK_SPEED_M_S or v <= -STICK_SPEED_M_S:
                    self._relock_armed[k] = True
                elif self._relock_armed[k]:
                    self._lock(k, float(d.qpos[c.qpos[k]]))

    # -- counters ---------------------------------------------------------- #

    def _raw_count(self, axis: int, q_m: float) -> int:
        # The reset position is taken in the middle of a count (0), so the
        # counter reads 0 for a +/- half-count deflection around it.
        return math.floor((q_m - self._q0_list[axis]) * self._counts_per_m_list[axis] + 0.5)

    def _read_counts(self) -> np.ndarray:
        faults = self.faults
        if faults.encoder_dead:
            raise CardError("encoder card: no response (injected fault)")
        qpos = self._physics.data.qpos.tolist()  # plain floats (see _q_list)
        slots = self._loop.qpos
        offset = self._board.count_offset
        q0, per_m, floor = self._q0_list, self._counts_per_m_list, math.floor
        modulus = self._count_modulus  # wrap_count_one, inline
        # Inline _raw_count and the wrap: this runs every control cycle.
        counts = [0] * N_AXES
        for k in range(N_AXES):
            counts[k] = (floor((qpos[slots[k]] - q0[k]) * per_m[k] + 0.5) + offset[k]) % modulus
        if faults.frozen_counts != _NOTHING_FROZEN:
            for k, frozen in enumerate(faults.frozen_counts):
                if frozen is not None:
                    counts[k] = frozen % modulus
        if self.options.encoder_noise_counts > 0.0:
            noise = self._rng.standard_normal(N_AXES) * self.options.encoder_noise_counts
            counts = [(n + round(e)) % modulus for n, e in zip(counts, noise.tolist(), strict=True)]
        return np.array(counts, dtype=np.uint32)

    def _preset_counts(self, counts: np.ndarray) -> None:
        qpos = self._physics.data.qpos
        slots = self._loop.qpos
        self._board.count_offset = [
            int(counts[k]) - self._raw_count(k, qpos[slots[k]]) for k in range(N_AXES)
        ]

    def _q_list(self) -> list[float]:
        """The actuated joints as plain floats (numpy scalars make the arithmetic after slow)."""
        qpos = self._physics.data.qpos.tolist()
        return [qpos[i] for i in self._loop.qpos]

    def _latch_index(self, q_before: list[float], q_after: list[float]) -> None:
        """Latch the count at each index pulse crossed (once per motor turn, exact count)."""
        two_pi = 2.0 * math.pi
        floor = math.floor
        gains, phases = self._loop.drives.motor_rad_per_m, self._index_angle
        for k in range(N_AXES):
            g = gains[k]
            phase = phases[k]
            before = floor((q_before[k] * g + phase) / two_pi)
            after = floor((q_after[k] * g + phase) / two_pi)
            if before == after:
                continue
            # The pulse at the turn boundary crossed last; its count is exact.
            boundary = max(before, after)
            q_index = (two_pi * boundary - phase) / g
            count = self._raw_count(k, q_index) + self._board.count_offset[k]
            self._board.index_seen[k] = True
            self._board.index_counts[k] = wrap_count_one(count, self.robot.cards.counter_bits)

    # -- fault handles (the outside world, not the controller) ------------- #

    def press_emergency_stop(self) -> None:
        """The operator presses the emergency-stop button (the input reads True)."""
        self._board.emergency_stop = True

    @property
    def time_s(self) -> float:
        """The simulated time since ``reset``, s (the clock a device emulated on the twin
        keeps, e.g. a Net F/T driver's in a test)."""
        return float(self._physics.data.time)

    def press_patient_stop(self) -> None:
        """The patient presses their stop button (a digital input; category 1)."""
        self._board.patient_stop = True

    def release_patient_stop(self) -> None:
        """The patient's button is released."""
        self._board.patient_stop = False

    def release_emergency_stop(self) -> None:
        """The button is released (the input reads False)."""
        self._board.emergency_stop = False

    def set_external_load(
        self, force_f_n: object = (0.0, 0.0, 0.0), torque_f_n_m: object = (0.0, 0.0, 0.0)
    ) -> None:
        """A load on the platform at ``O_m`` in ``{f}`` (a patient's leg), held until changed.

        Raises:
            ValueError: not three finite numbers each.
        """
        force = np.asarray(force_f_n, dtype=float)
        torque = np.asarray(torque_f_n_m, dtype=float)
        if (
            force.shape != (3,)
            or torque.shape != (3,)
            or not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque)))
        ):
            raise ValueError(
                f"Twin.set_external_load: expected 3 finite numbers each, got {force!r}, {torque!r}"
            )
        self._physics.set_platform_load(force, torque)

    # -- truth ------------------------------------------------------------- #

    def drive_status(self) -> tuple[list[float], bool, bool, list[float]]:
        """Cheap truth for per-cycle probes: ``(q, drives powered, all brakes engaged,
        DAC volts as commanded)`` (a stuck output reads back otherwise)."""
        board = self._board
        powered = board.relay_ok and board.amplifier_enable and self.faults.powered
        return self._q_list(), powered, bool(self._engaged.all()), list(board.volts_list)

    def actuated_truth(self, out: np.ndarray) -> None:
        """Write the true ``q`` (m), ``q_dot`` (m/s) and motor currents (A) into ``out`` ``(12,)``.

        Cheap (no MuJoCo call): for recorders that sample every cycle; ``state()``
        is the complete, slower view.
        """
        d = self._physics.data
        c = self._loop
        qpos, qvel = d.qpos.tolist(), d.qvel.tolist()  # one store of 12 floats below
        p0, p1, p2, p3 = c.qpos
        v0, v1, v2, v3 = c.dofs
        out[:] = [qpos[p0], qpos[p1], qpos[p2], qpos[p3],
                  qvel[v0], qvel[v1], qvel[v2], qvel[v3], *self._current]  # fmt: skip

    def patient_truth(self, out: np.ndarray) -> None:
        """Write the true leg angles (4, rad) then the true knee load (6, KNEE_LOAD_FRAME,
        thigh on shank, N and N m) into ``out`` ``(10,)``.

        Cheap (no MuJoCo call): the angles are now, the knee load as MuJoCo computed it
        at the start of the last physics step. NaN without a patient.
        """
        p = self._physics
        if self.patient is None:
            out[:] = math.nan
            return
        out[:] = [*p.leg_angles(), *p.knee_reading()]

    def sensor_mean_truth(self) -> list[float]:
        """:meth:`sensor_truth` averaged over the physics steps since the last call (the
        sensor's anti-aliasing filter: each sample is the mean over its period); the
        instantaneous value when no step has run since."""
        n = self._ft_steps
        if n == 0:
            return self.sensor_truth()
        mean = [-v / n for v in self._ft_sum]
        self._ft_sum[:] = [0.0] * 6
        self._ft_steps = 0
        return mean

    def sensor_truth(self) -> list[float]:
        """The true wrench the footplate exerts on the force sensor: ``(Fx, Fy, Fz, Tx, Ty,
        Tz)`` in ``{s}``, moment about its origin (what an ideal sensor would read), as of
        the start of the last physics step.

        Raises:
            RuntimeError: the model has no footplate.
        """
        if not self._physics.has_footplate:
            raise RuntimeError("Twin.sensor_truth: the model has no footplate")
        return [-v for v in self._physics.ft_reading()]

    def body_transforms(self) -> dict[str, np.ndarray]:
        """Pose ``T_f_body`` ``(4, 4)`` of every moving body now, by name.

        Body frames are the DH frames of tables 1 and 2 (:mod:`rehabpm.description.mjcf`):
        ``ups{i}_cross`` {1}, ``ups{i}_body`` {2}, ``ups{i}_rod`` {3};
        ``rpu_body`` {1}, ``rpu_rod`` {2}, ``rpu_cross`` {3}; ``platform`` {m}.
        """
        p = self._physics
        p.kinematics()
        return p.body_transforms()

    def state(self) -> TwinState:
        """The twin's true state now (copies)."""
        p = self._physics
        p.forward()  # positions-dependent quantities at this state
        origin, R = p.platform_transform()
        pose = np.array(
            [origin[0], origin[2], math.atan2(R[0, 2], R[2, 2]), math.atan2(R[1, 0], R[1, 1])]
        )
        ups = np.zeros((N_UPS, 6))
        ups[:, :3] = p.ups_joint_values()
        ups[:, 3:] = np.stack(spherical_angles(self.robot.geometry, p.rod_rotations(), R), axis=-1)
        passive = JointCoordinates(ups=ups, rpu=p.rpu_joint_values(), status=np.int8(0))
        force = (
            p.drive_forces()
            + p.damping_forces()
            + p.friction_forces()
            + p.lock_forces(self._locked)
        )
        return TwinState(
            time_s=float(p.time_s),
            q=p.q().copy(),
            q_dot=p.q_dot().copy(),
            pose=pose,
            platform_off_plane=(float(origin[1]), float(R[1, 2])),
            passive=passive,
            motor_current_a=np.array(self._current),
            actuator_force_n=force,
            brakes_engaged=np.array(
                [not (self._board.relay_ok and r) for r in self._board.brake_release]
            ),
            brakes_locked=self._locked.copy(),
            amplifier_enabled=bool(self._board.relay_ok and self._board.amplifier_enable),
            closure_error_m=float(np.max(p.closure_errors())),
            **self._leg_state(),
        )

    def _leg_state(self) -> dict[str, np.ndarray]:
        if self.patient is None:
            return {}
        p = self._physics
        return {
            "leg_angles": np.array(p.leg_angles()),
            "leg_rates": np.array(p.leg_rates()),
            "knee_load": np.array(p.knee_reading()),
            "foot_wrench_f": p.foot_wrench_f(p.strap_point()),
        }
