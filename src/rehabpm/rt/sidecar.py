"""Sidecar processes: the bridges' work, kept out of the loop's process.

A bridge (the ROS 2 bridge, the transport of a distributed group, the
recorder's writer) runs as ``python -m <module> CONFIG.json``, a child of the
run that meets the loop in shared memory (:mod:`rehabpm.rt.shm`). Both sides
are here:

- :class:`Sidecar`, the run's side: starts, watches and stops the child;
- :class:`SidecarProcess`, the child's side: the lifecycle every sidecar
  shares (attach the shared memory, serve until the run says it is over,
  write a report, let go); each bridge subclasses it;
- :func:`sidecar_main`, the child's entry point: it dies with the run
  (:class:`~rehabpm.rt.shm.ParentWatch`), stays off the loop's CPU
  (:func:`~rehabpm.rt.shm.keep_off_cpu`) and runs its :class:`SidecarProcess`.

A sidecar made with ``fork=True`` (the recorder's writer) is forked from the
run's process when that has no other thread: it starts with everything
imported, where a new Python spends about half a second of CPU importing, on
the core next to the loop's. Its module names the class it runs
(``SIDECAR``). With another thread in the process it is started as above: a
fork copies only the calling thread, so a lock another thread held would
stay locked in the child.
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rehabpm.rt.shm import ParentWatch, keep_off_cpu

__all__ = [
    "ForkedChild",
    "Sidecar",
    "SidecarError",
    "SidecarProcess",
    "can_fork",
    "process_alive",
    "run_sidecar",
    "sidecar_main",
]


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` (on this host) still runs: it answers signal 0 and is not
    a zombie (a dead child its parent has not reaped yet answers the signal too)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by someone else
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):  # no /proc: the signal's answer stands
        return True
    return state not in ("Z", "X")


class SidecarError(RuntimeError):
    """A sidecar did not start, ended early, or did not stop."""


class Sidecar:
    """One child process ``python -m module CONFIG.json`` of the run."""

    def __init__(self, module: str, what: str, *, fork: bool = False) -> None:
        self.module = module
        self.what = what
        self.fork = fork
        """Fork the child when this process has no other thread (see the module doc)."""
        self.workdir = Path(tempfile.mkdtemp(prefix="rehabpm_sidecar_"))
        self.process: subprocess.Popen | ForkedChild | None = None
        self._stderr = None

    @property
    def report_path(self) -> Path:
        """Where the child may write its report (JSON)."""
        return self.workdir / "report.json"

    def start(self, config: dict) -> None:
        path = self.workdir / "config.json"
        path.write_text(json.dumps(config))
        self._stderr = open(self.workdir / "stderr.txt", "wb")  # closed by close()
        if self.fork and can_fork():
            self.process = ForkedChild.start(self.module, config, self._stderr.fileno())
            return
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

    def collect_report(self, timeout_s: float) -> dict:
        """:meth:`finish`, then the child's report (at :attr:`report_path`); its
        ``error`` says so if the child was killed or wrote no report."""
        killed = self.finish(timeout_s)
        report = self.read_report()
        if report is None:
            report = {"error": killed or f"{self.what} ended without a report: "
                                         f"{self.stderr_tail()}"}  # fmt: skip
        report["error"] = report.get("error") or killed
        return report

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


def can_fork() -> bool:
    """This process has no other Python thread: a sidecar made with ``fork`` is forked.

    Native threads of libraries (OpenBLAS's pool, a DDS participant's) are not
    counted: a forked sidecar must not use their libraries' locks (the recorder's
    writer does not: it runs numpy's elementwise arithmetic, zstd and file writes).
    """
    return threading.active_count() == 1


class ForkedChild:
    """A sidecar forked from this process, behind the calls :class:`Sidecar` makes of a
    ``subprocess.Popen`` (``poll``, ``wait``, ``kill``, ``returncode``)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    @classmethod
    def start(cls, module: str, config: dict, stderr_fd: int) -> ForkedChild:
        """Fork; the child runs ``module.SIDECAR`` on ``config`` and leaves with
        ``os._exit`` (never through the parent's code, its ``atexit`` or its finalisers)."""
        sys.stderr.flush()
        pid = os.fork()
        if pid:
            return cls(pid)
        code = 1
        try:
            os.dup2(stderr_fd, 2)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            # The parent's sys.stderr may be anything (a test's capture): use the fds.
            sys.stdout = open(1, "w", closefd=False)  # left by os._exit, never closed
            sys.stderr = open(2, "w", closefd=False)
            _forget_shared_memory_tracking()
            run_sidecar(importlib.import_module(module).SIDECAR, config)
            code = 0
        except BaseException:
            traceback.print_exc()
        finally:
            sys.stderr.flush()
            os._exit(code)

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"sidecar {self.pid}", timeout)
            time.sleep(0.002)
        return self.returncode

    def kill(self) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:  # ended in between
                pass


def _forget_shared_memory_tracking() -> None:
    """In a forked child: leave the shared memory's tracking to the parent.

    A forked child shares its parent's ``multiprocessing`` resource tracker. Before
    Python 3.13, attaching a segment registers it there and ``rt.shm`` unregisters
    it again, which would take the parent's own registration (the creator's, who
    unlinks it) away. The child neither creates nor unlinks a segment.
    """
    from multiprocessing import resource_tracker

    def untracked(name: str, rtype: str) -> None:
        return None

    resource_tracker.register = untracked
    resource_tracker.unregister = untracked


class SidecarProcess:
    """The child's side of a sidecar; a bridge subclasses it.

    :meth:`run` is the lifecycle: :meth:`serve` until the run says it is over
    (or is gone), then the report: :meth:`report`, with the error that ended
    :meth:`serve` if one did and the CPUs the process ran on, handed to
    :meth:`write_report`; last, the shared memory taken with :meth:`attach` is
    let go. A sidecar whose run is gone (killed) writes no report: nobody is
    there to read it.
    """

    def __init__(self, config: dict) -> None:
        self.config = config
        """The run's configuration of this sidecar (``CONFIG.json``)."""
        self.parent: ParentWatch | None = None
        """Whether the run is still there (set by :func:`sidecar_main`)."""
        self.affinity: str | None = None
        """The CPUs this process runs on, as :func:`~rehabpm.rt.shm.keep_off_cpu` says."""
        self._attached: list = []

    def attach(self, kind: Any, spec: dict) -> Any:
        """``kind.attach(spec)`` (shared memory the run created: a
        :class:`~rehabpm.rt.shm.SharedRing`, a :class:`~rehabpm.rt.shm.SharedBlock`,
        ...), closed after the report."""
        shared = kind.attach(spec)
        self._attached.append(shared)
        return shared

    def parent_alive(self) -> bool:
        """The run is still there (always, outside :func:`sidecar_main`)."""
        return self.parent is None or self.parent.alive()

    def serve(self) -> None:
        """The sidecar's work, until the run says it is over or is gone."""
        raise NotImplementedError

    def report(self) -> dict:
        """What the run gets back (JSON); an ``error`` of its own is kept."""
        return {}

    def write_report(self, report: dict) -> None:
        """Hand the report to the run: by default the file ``config["report"]``."""
        Path(self.config["report"]).write_text(json.dumps(report))

    def run(self) -> None:
        error = None
        try:
            self.serve()
        except BaseException as exc:  # reported to the run
            error = f"{type(exc).__name__}: {exc}"
        try:
            if self.parent_alive():
                report = {"error": None, **self.report(), "sidecar_affinity": self.affinity}
                report["error"] = error or report["error"]
                self.write_report(report)
        finally:
            self.close()

    def close(self) -> None:
        """Let go of the shared memory (the run unlinks it)."""
        while self._attached:
            self._attached.pop().close()


def sidecar_main(argv: list[str], cls: type[SidecarProcess]) -> None:
    """The child's side: read the config, die with the run, stay off the loop's CPU, run."""
    run_sidecar(cls, json.loads(Path(argv[0]).read_text()))


def run_sidecar(cls: type[SidecarProcess], config: dict) -> None:
    """Die with the run, stay off the loop's CPU, run ``cls(config)``."""
    watch = ParentWatch()
    affinity = keep_off_cpu(config.get("loop_cpu"))
    sidecar = cls(config)
    sidecar.parent = watch
    sidecar.affinity = affinity
    sidecar.run()
