"""Sidecar processes: the bridges' work, kept out of the loop's process.

A bridge (ROS 2, the transport of a distributed group) runs as ``python -m
<module> CONFIG.json``, a child of the run that meets the loop in shared
memory (:mod:`rehabpm.rt.shm`). :class:`Sidecar` starts, watches and stops
one from the run's side; :func:`sidecar_main` is the child's entry point: it
dies with the run (:class:`~rehabpm.rt.shm.ParentWatch`) and stays off the
loop's CPU (:func:`~rehabpm.rt.shm.keep_off_cpu`).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["Sidecar", "SidecarError", "sidecar_main"]


class SidecarError(RuntimeError):
    """A sidecar did not start, ended early, or did not stop."""


class Sidecar:
    """One child process ``python -m module CONFIG.json`` of the run."""

    def __init__(self, module: str, what: str) -> None:
        self.module = module
        self.what = what
        self.workdir = Path(tempfile.mkdtemp(prefix="rehabpm_sidecar_"))
        self.process: subprocess.Popen | None = None
        self._stderr = None

    @property
    def report_path(self) -> Path:
        """Where the child may write its report (JSON)."""
        return self.workdir / "report.json"

    def start(self, config: dict) -> None:
        path = self.workdir / "config.json"
        path.write_text(json.dumps(config))
        self._stderr = open(self.workdir / "stderr.txt", "wb")  # closed by close()
        self.process = subprocess.Popen(
            [sys.executable, "-m", self.module, str(path)],
            stdout=subprocess.DEVNULL,
            stderr=self._stderr,
        )

    def stderr_tail(self, n: int = 2000) -> str:
        if self._stderr is not None and not self._stderr.closed:
            self._stderr.flush()
        path = self.workdir / "stderr.txt"
        return path.read_text(errors="replace")[-n:] if path.is_file() else ""

    def wait_for(self, condition: Callable[[], bool], deadline: float, what: str) -> None:
        """Poll ``condition`` until it holds; :class:`SidecarError` if the child ends or
        ``deadline`` (``time.monotonic()``) passes first (the child is then stopped)."""
        while not condition():
            if self.process.poll() is not None:
                error = self.stderr_tail()
                self.close()
                raise SidecarError(f"{self.what} ended while waiting for {what}: {error}")
            if time.monotonic() > deadline:
                self.kill()
                self.close()
                raise SidecarError(f"{self.what}: timed out waiting for {what}")
            time.sleep(0.005)

    def finish(self, timeout_s: float) -> str | None:
        """Wait for the child to end (it was told to); kill it after ``timeout_s``.
        Returns an error text, or ``None`` if it ended by itself."""
        if self.process is None:
            return None
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            return f"{self.what} did not stop within {timeout_s:.0f} s: killed"
        return None

    def read_report(self) -> dict | None:
        path = self.report_path
        return json.loads(path.read_text()) if path.is_file() else None

    def kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()

    def close(self) -> None:
        """Close the log and remove the work folder (the child has ended)."""
        if self._stderr is not None and not self._stderr.closed:
            self._stderr.close()
        if self.process is None or self.process.poll() is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)


def sidecar_main(argv: list[str], factory: Callable[[dict], object]) -> None:
    """The child's side: read the config, die with the run, stay off the loop's CPU, run."""
    from rehabpm.rt.shm import ParentWatch, keep_off_cpu

    watch = ParentWatch()
    config = json.loads(Path(argv[0]).read_text())
    affinity = keep_off_cpu(config.get("loop_cpu"))
    sidecar = factory(config)
    sidecar.parent = watch
    sidecar.affinity = affinity
    sidecar.run()
