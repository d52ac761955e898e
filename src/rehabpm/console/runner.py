"""The console's run process: one session or one range-of-motion calibration, with the
operator link (``python -m rehabpm.console.runner``; started by :mod:`.runs`).

::

    REHABPM_CONSOLE_DB=URL python -m rehabpm.console.runner --spec-file F --result-file R \\
        --operator USER session --patient CODE --program NAME [--duration S] [--seed N] \\
        [--fit-to-patient]
    REHABPM_CONSOLE_DB=URL python -m rehabpm.console.runner ... calibrate --patient CODE

1. opens the database (the URL from the environment: it may hold a password);
2. makes the :class:`~rehabpm.console.link.OperatorChannel` (this process owns its
   shared memory) and writes its spec to ``--spec-file`` (atomically);
3. waits for the console's first heartbeat (no operator, no motion);
4. runs the session (:func:`rehabpm.sessions.runner.run_session`) or the calibration
   (:func:`rehabpm.sessions.calibration.calibrate_range`) on the real-time executor, each
   exercise with a new operator attachment, writing its status into the channel between
   exercises; the session goes on to its next exercise only while the console's heartbeat
   is fresh and no stop or end was asked;
5. writes ``--result-file`` (JSON: the session's id and status, or the calibration's
   extremes, or the error) and removes the channel.

If the console dies, its heartbeat stops: the loop's protective stop (``OPERATOR_LOST``)
ends the exercise, the session is marked "stopped", this process writes its result and
exits. Nothing of the console (web server, threads) runs here, so the loop shares its
process with nothing of it.

Exit codes: 0 the run happened (whatever its status), 1 an error (in the result file),
3 no heartbeat came from the console.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import Any

__all__ = ["DB_ENV", "EXIT_ERROR", "EXIT_NO_OPERATOR", "OPERATOR_WAIT_S", "main"]

DB_ENV = "REHABPM_CONSOLE_DB"
"""The environment variable that holds the database's URL for the runner."""
OPERATOR_WAIT_S = 30.0
"""How long the runner waits for the console's first heartbeat, s."""
HEARTBEAT_FRESH_S = 0.5
"""A heartbeat older than this between two exercises ends the session (the loop's own
timeout, ``OperatorLink.heartbeat_timeout_s``)."""
EXIT_ERROR = 1
EXIT_NO_OPERATOR = 3


def _write_json(path: Path, payload: dict) -> None:
    """Write ``payload`` so that a reader sees the whole file or none of it."""
    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(payload, default=_plain) + "\n")
    os.replace(partial, path)


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "isoformat"):
        return value.isoformat()
    return str(value)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m rehabpm.console.runner", description=__doc__)
    parser.add_argument("--spec-file", type=Path, required=True)
    parser.add_argument("--result-file", type=Path, required=True)
    parser.add_argument("--operator", required=True, help="The console user who started it.")
    parser.add_argument("--db", default=None, help=f"Default: ${DB_ENV}.")
    commands = parser.add_subparsers(dest="command", required=True)
    session = commands.add_parser("session")
    session.add_argument("--patient", required=True)
    session.add_argument("--program", required=True)
    session.add_argument("--duration", type=float, default=None)
    session.add_argument("--seed", type=int, default=None)
    session.add_argument("--fit-to-patient", action="store_true",
                         help="Run the program fitted to the patient's knee range.")  # fmt: skip
    calibrate = commands.add_parser("calibrate")
    calibrate.add_argument("--patient", required=True)
    return parser


def _terminate(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)  # run the finally blocks: the result, the shared memory


def main(argv: list[str] | None = None) -> int:
    """Run what the command line says; see the module docstring."""
    args = _parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    url = args.db or os.environ.get(DB_ENV)
    if not url:
        print(f"error: no database (--db or ${DB_ENV})", file=sys.stderr)
        return EXIT_ERROR
    # Imported here, not at the top: the console imports this module for its constants
    # and must not load the loop's packages (MuJoCo) into its own process.
    from rehabpm.console.link import OperatorChannel
    from rehabpm.sessions.db import open_database

    result: dict[str, Any] = {"kind": args.command, "pid": os.getpid()}
    db = open_database(url, create=False)
    channel = OperatorChannel.create()
    code = 0
    try:
        _write_json(args.spec_file, {"channel": channel.spec, "pid": os.getpid()})
        if not channel.wait_for_operator(OPERATOR_WAIT_S, fresh_s=HEARTBEAT_FRESH_S):
            result["error"] = f"no heartbeat from the console in {OPERATOR_WAIT_S:.0f} s"
            code = EXIT_NO_OPERATOR
            return code
        channel.write_status({"state": "starting", "kind": args.command})
        if args.command == "session":
            result.update(_session(db, channel, args))
        else:
            result.update(_calibration(db, channel, args))
        return code
    except Exception as exc:
        traceback.print_exc()
        result["error"] = f"{exc.__class__.__name__}: {exc}"
        code = EXIT_ERROR
        return code
    finally:
        result["finished_wall_s"] = time.time()
        try:
            _write_json(args.result_file, result)
            channel.write_status({"state": "finished", **result})
        finally:
            channel.close()
            db.close()


def _session(db: Any, channel: Any, args: argparse.Namespace) -> dict:
    from rehabpm.sessions.models import SessionRecord
    from rehabpm.sessions.runner import run_session

    status: dict[str, Any] = {"state": "starting", "kind": "session"}

    def on_event(kind: str, data: dict) -> None:
        # The console needs where the session is, not the metrics or the events (those
        # come through the events block and the database): the status block stays small.
        state = {"exercise_started": "running", "exercise_finished": "between"}.get(
            kind, "finishing"
        )
        status.update({k: v for k, v in data.items() if k not in ("metrics", "events")})
        status.update(state=state, exercise_index=data.get("index", status.get("exercise_index")))
        channel.write_status(json.loads(json.dumps(status, default=_plain)))

    def should_continue() -> bool:
        command = channel.command()
        fresh = channel.heartbeat_age_s() <= HEARTBEAT_FRESH_S
        return fresh and not command["stop"] and not command["end"]

    session_id = run_session(
        db, args.patient, args.program, operator=args.operator, seed=args.seed,
        realtime=True, duration_s=args.duration,
        attachments_for=lambda _k, _planned: [channel.attachment()],
        on_event=on_event, should_continue=should_continue, fit_to_patient=args.fit_to_patient,
    )  # fmt: skip
    with db.session() as session:
        record = session.get(SessionRecord, session_id)
        return {"session_id": session_id, "status": record.status,
                "stop_reason": record.stop_reason}  # fmt: skip


def _calibration(db: Any, channel: Any, args: argparse.Namespace) -> dict:
    from rehabpm.sessions.calibration import calibrate_range

    channel.write_status({"state": "running", "kind": "calibration", "patient": args.patient})
    calibration = calibrate_range(
        db, args.patient, by=args.operator, realtime=True, attachments=[channel.attachment()]
    )
    return {
        "calibration": {
            "id": calibration.id,
            "patient": args.patient,
            "measured_min_deg": calibration.measured_min_deg,
            "measured_max_deg": calibration.measured_max_deg,
            "accepted": calibration.accepted,
        }
    }


if __name__ == "__main__":
    sys.exit(main())
