"""A stand-in for the console's run process, so that a test holds a run without a twin.

The console starts ``<python> -m rehabpm.console.runner --spec-file F --result-file R
--operator U session|calibrate ...`` (``rehabpm.console.runs.RunManager``). Given
``RunManager(db, python=stub_python(folder, hold=...))`` it starts this file instead:

- ``hold=False``: it exits at once, having made nothing (the run "fails" at once); what
  the fuzzing test needs: every start is real up to the process, and no twin starts.
- ``hold=True``: it makes a real :class:`~rehabpm.console.link.OperatorChannel`, writes
  its spec, waits for the console's heartbeat and publishes a live row every 20 ms
  (safety mode ``RUN``) until the console asks to stop or end (or its heartbeat is 2 s
  old); then it writes its result (``{"ended_by": "stop" | "end" | "heartbeat"}``) and
  exits. The run lasts as long as the test wants: the test ends it itself.

It imports numpy and the channel only (no MuJoCo): it starts in a fraction of a second.
"""

from __future__ import annotations

import argparse
import json
import os
import stat
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()


def stub_python(folder: Path, *, hold: bool) -> str:
    """An executable in ``folder`` that runs this stub with the console's arguments."""
    path = Path(folder) / ("stub-runner-hold" if hold else "stub-runner-exit")
    flag = "--hold" if hold else "--exit"
    path.write_text(f'#!/bin/sh\nexec "{sys.executable}" "{HERE}" {flag} "$@"\n')
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return str(path)


def _write_json(path: Path, payload: dict) -> None:
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(payload))
    os.replace(partial, path)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--hold", action="store_true")
    parser.add_argument("--exit", action="store_true")
    parser.add_argument("-m", dest="module")
    parser.add_argument("--spec-file", type=Path, required=True)
    parser.add_argument("--result-file", type=Path, required=True)
    parser.add_argument("--operator", required=True)
    args, _rest = parser.parse_known_args(argv)
    if not args.hold:
        return 0
    import numpy as np

    from rehabpm.components.safety_events import SafetyMode
    from rehabpm.console.link import LIVE_COLUMNS, OperatorChannel

    channel = OperatorChannel.create()
    live = channel.loop_resources()["operator_live"]
    from rehabpm.geometry import Geometry

    row = np.zeros(len(LIVE_COLUMNS))
    row[LIVE_COLUMNS.index("mode")] = float(SafetyMode.RUN.value)
    for name, value in zip(("x", "z", "pitch", "yaw"), Geometry.upv_lab_config1().home_pose,
                           strict=True):  # fmt: skip
        row[LIVE_COLUMNS.index(name)] = value  # the 3D view draws the robot at home
    started = time.monotonic()
    ended_by = "heartbeat"
    try:
        _write_json(args.spec_file, {"channel": channel.spec, "pid": os.getpid()})
        if not channel.wait_for_operator(30.0, fresh_s=2.0):
            return 3
        channel.write_status({"state": "running", "kind": "session"})
        while channel.heartbeat_age_s() < 2.0:
            command = channel.command()
            if command["stop"]:
                ended_by = "stop"
                break
            if command["end"]:
                ended_by = "end"
                break
            row[LIVE_COLUMNS.index("time_s")] = time.monotonic() - started
            live.offer(row)
            time.sleep(0.02)
        return 0
    finally:
        _write_json(args.result_file, {"kind": "session", "ended_by": ended_by})
        channel.close()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
