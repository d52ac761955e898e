"""What the operating system offers a real-time loop, each reported as taken or not.

- absolute sleeps on ``CLOCK_MONOTONIC`` (``clock_nanosleep`` with
  ``TIMER_ABSTIME``, through libc), so deadlines do not drift;
- ``SCHED_FIFO`` at a priority, for the calling thread;
- CPU affinity of the calling thread;
- ``mlockall`` (no page faults from swapped-out memory);
- no timer slack (``PR_SET_TIMERSLACK``) for the thread's sleeps;
- the garbage collector frozen (``gc.freeze``) and disabled during the loop.

Nothing here raises when refused: each call returns what took effect and why
not, and the executor reports it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import time

__all__ = ["RealtimeSetup", "helper_priority", "helper_setup", "sleep_until_ns"]

_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1
_MCL_CURRENT = 1
_MCL_FUTURE = 2
_PR_SET_TIMERSLACK = 29


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_libc():
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                                         ctypes.POINTER(_Timespec)]  # fmt: skip
        return libc
    except (OSError, AttributeError):
        return None


_LIBC = _load_libc()
_TS = _Timespec()


def sleep_until_ns(deadline_ns: int) -> None:
    """Sleep until ``time.monotonic_ns() >= deadline_ns`` (absolute where libc allows)."""
    if _LIBC is not None:
        _TS.tv_sec, _TS.tv_nsec = divmod(deadline_ns, 1_000_000_000)
        while _LIBC.clock_nanosleep(_CLOCK_MONOTONIC, _TIMER_ABSTIME, ctypes.byref(_TS), None) == 4:
            pass  # EINTR: sleep again to the same absolute deadline
        return
    remaining = deadline_ns - time.monotonic_ns()
    if remaining > 0:
        time.sleep(remaining / 1e9)


class RealtimeSetup:
    """Apply (and later undo) the real-time settings for the calling thread."""

    def __init__(self, *, priority: int | None, cpu: int | None, lock_memory: bool = True) -> None:
        self.priority = priority
        self.cpu = cpu
        self.lock_memory = lock_memory
        self.report: dict[str, dict] = {}
        self._old_policy: tuple[int, os.sched_param] | None = None
        self._old_affinity: set[int] | None = None
        self._locked = False
        self._gc_was_enabled = False

    def apply(self) -> dict[str, dict]:
        self.report = {
            "absolute_sleep": {"taken": _LIBC is not None,
                               "detail": "clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)"
                               if _LIBC is not None else "libc not found: relative sleeps"},
            "sched_fifo": self._sched_fifo(),
            "affinity": self._affinity(),
            "locked_memory": self._mlockall(),
            "timer_slack": self._timer_slack(),
        }  # fmt: skip
        self._gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self.report["gc_frozen"] = {"taken": True, "detail": "gc.freeze() and gc.disable()"}
        return self.report

    def apply_scheduling(self) -> dict[str, dict]:
        """Only the priority and the CPU, for a helper thread (:func:`helper_setup`)."""
        self.report = {"sched_fifo": self._sched_fifo(), "affinity": self._affinity()}
        return self.report

    def undo(self) -> None:
        if "gc_frozen" in self.report:
            if self._gc_was_enabled:
                gc.enable()
            gc.unfreeze()
        if self._locked and _LIBC is not None:
            _LIBC.munlockall()
        if self._old_policy is not None:
            try:
                os.sched_setscheduler(0, *self._old_policy)
            except OSError:
                pass
        if self._old_affinity is not None:
            try:
                os.sched_setaffinity(0, self._old_affinity)
            except OSError:
                pass

    def _sched_fifo(self) -> dict:
        if self.priority is None:
            return {"taken": False, "detail": "not asked (priority not set)"}
        if not hasattr(os, "sched_setscheduler"):
            return {"taken": False, "detail": "os.sched_setscheduler not available"}
        try:
            self._old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
        except (OSError, ValueError) as exc:
            self._old_policy = None
            return {"taken": False, "detail": f"SCHED_FIFO {self.priority} refused: {exc}"}
        return {"taken": True, "detail": f"SCHED_FIFO priority {self.priority}"}

    def _affinity(self) -> dict:
        if self.cpu is None:
            return {"taken": False, "detail": "not asked (cpu not set)"}
        if not hasattr(os, "sched_setaffinity"):
            return {"taken": False, "detail": "os.sched_setaffinity not available"}
        try:
            self._old_affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {self.cpu})
        except (OSError, ValueError) as exc:
            self._old_affinity = None
            return {"taken": False, "detail": f"CPU {self.cpu} refused: {exc}"}
        return {"taken": True, "detail": f"pinned to CPU {self.cpu}"}

    def _timer_slack(self) -> dict:
        # Linux adds up to 50 us of "timer slack" to a normal thread's sleeps
        # (none for SCHED_FIFO threads); 1 ns asks for none.
        if _LIBC is None or not hasattr(_LIBC, "prctl"):
            return {"taken": False, "detail": "prctl not available"}
        if _LIBC.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(1), 0, 0, 0) != 0:
            return {"taken": False, "detail": f"prctl refused: {os.strerror(ctypes.get_errno())}"}
        return {"taken": True, "detail": "PR_SET_TIMERSLACK 1 ns"}

    def _mlockall(self) -> dict:
        if not self.lock_memory:
            return {"taken": False, "detail": "not asked"}
        if _LIBC is None:
            return {"taken": False, "detail": "libc not found"}
        if _LIBC.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
            errno = ctypes.get_errno()
            return {"taken": False, "detail": f"mlockall refused: {os.strerror(errno)}"}
        self._locked = True
        return {"taken": True, "detail": "mlockall(MCL_CURRENT | MCL_FUTURE)"}


def helper_priority(loop_priority: int | None) -> int | None:
    """The ``SCHED_FIFO`` priority of a helper thread of a loop at ``loop_priority``."""
    return None if loop_priority is None else max(int(loop_priority) - 1, 1)


def helper_setup(loop_priority: int | None, cpu: int | None) -> RealtimeSetup:
    """Scheduling for another Python thread of a real-time loop's process.

    Such a thread (the executor's waiting thread with its progress, a bridge's
    status writer, a distributed group's watcher) runs ``SCHED_FIFO`` one below
    the loop, on the loop's CPU. Why: CPython hands the GIL over by a forced
    switch, in which the holder drops it and then waits until the thread that
    asked for it has taken it. An asker of the normal class waits for the fair
    scheduler, among every other normal task: the loop then waits too, for
    milliseconds and, on this shared 2-CPU machine under load, for up to 100 ms
    (docs/performance.md). On the loop's CPU, one below it, the helper runs as
    soon as the loop waits, and nothing but the loop preempts it while it holds
    the GIL. Call :meth:`RealtimeSetup.apply_scheduling` on the helper thread
    itself; nothing is taken when the loop has no priority.
    """
    return RealtimeSetup(priority=helper_priority(loop_priority), cpu=cpu, lock_memory=False)
