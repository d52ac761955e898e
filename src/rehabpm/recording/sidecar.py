"""The recorder's process: ``python -m rehabpm.recording.sidecar CONFIG.json``.

:class:`~rehabpm.recording.writer.RecorderProcess` starts it for a real-time
run; it attaches the row ring, its status block and the
:class:`~rehabpm.recording.writer.EventMailbox`, writes the bag with a
:class:`~rehabpm.recording.writer.RecordingWriter` until the run closes the
ring, and reports the counts.
"""

from __future__ import annotations

import sys
import time

from rehabpm.recording.writer import CLOSED, FAILED, READY, EventMailbox, RecordingWriter
from rehabpm.robot import Robot
from rehabpm.rt.shm import SharedBlock, SharedRing
from rehabpm.rt.sidecar import SidecarProcess, sidecar_main

__all__ = ["RecorderSidecar", "main"]


class RecorderSidecar(SidecarProcess):
    """Drains the run's ring into the bag; says ``FAILED`` (and why) if writing fails."""

    def __init__(self, config: dict) -> None:
        super().__init__(config)
        self.ring = self.attach(SharedRing, config["ring"])
        self.status = self.attach(SharedBlock, config["status"])
        self.mailbox = self.attach(EventMailbox, config["events"])
        self.writer = RecordingWriter(
            config["directory"],
            self.ring,
            Robot.load(config["robot"]).geometry,
            events=self.mailbox,
        )

    def serve(self) -> None:
        writer = self.writer
        try:
            writer.open()
        except BaseException as exc:
            writer.error_text = f"{type(exc).__name__}: {exc}"
        else:
            self.ring.set_flag(READY)
            writer.write_until(self._stopped)
        if writer.error_text is not None:
            self.status.write(writer.error_text.encode()[:4096])
            self.ring.set_flag(FAILED)

    def _stopped(self, poll_s: float) -> bool:
        time.sleep(poll_s)
        # The run closed the ring, or it is gone (killed: then so are we, by
        # PR_SET_PDEATHSIG, unless that came too late).
        return self.ring.flag(CLOSED) or not self.parent_alive()

    def report(self) -> dict:
        report = self.writer.report()
        del report["rows_dropped"]  # the run counts them (the producer's side)
        return report


def main(argv: list[str]) -> None:
    """The recorder's process (:class:`~rehabpm.recording.writer.RecorderProcess` runs it)."""
    sidecar_main(argv, RecorderSidecar)


if __name__ == "__main__":
    main(sys.argv[1:])
