"""The dead-man hold of the guided steps: motion only while the operator holds a key.

:class:`KeyHold` reads the terminal in cbreak mode (no echo, no line buffering). A
held key repeats (the terminal's auto-repeat, typically 25-33 a second after a
first delay of 250-600 ms): the hold *arms* once a second key event follows the
first within ``arm_s``, and is released when no event came for ``release_s``. So a
single tap never moves anything, and letting go stops the motion within
``release_s`` (0.2 s: 0.4 mm at the guided steps' 2 mm/s). Any key counts, except
``q`` and Ctrl-C, which release at once.

It needs a terminal; the twin's steps may run without a hold (``--hold none``).
"""

from __future__ import annotations

import os
import select
import sys
import termios
import time
import tty
from typing import Self

__all__ = ["KeyHold", "NoTerminalError"]

RELEASE_KEYS = (b"q", b"\x03")


class NoTerminalError(RuntimeError):
    """The dead-man hold needs a terminal and there is none."""


class KeyHold:
    """A held key as the dead-man hold (a context manager: the terminal is restored).

    Args:
        fd: the terminal's file descriptor (default: standard input).
        release_s: no key event for this long releases the hold.
        arm_s: the second key event must come within this of the first to arm it.
        clock: the time source (``time.monotonic``).
    """

    def __init__(
        self, fd: int | None = None, *, release_s: float = 0.2, arm_s: float = 1.0,
        clock=time.monotonic,
    ) -> None:  # fmt: skip
        try:
            self.fd = sys.stdin.fileno() if fd is None else fd
        except (OSError, ValueError):  # standard input replaced by something without a file
            self.fd = -1
        if self.fd < 0 or not os.isatty(self.fd):
            raise NoTerminalError(
                "the dead-man hold reads a held key from a terminal, and this is not one"
            )
        self.release_s = release_s
        self.arm_s = arm_s
        self._clock = clock
        self._saved: list | None = None
        self._first: float | None = None
        self._last: float | None = None
        self._armed = False
        self._released = False

    def __enter__(self) -> Self:
        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def _drain(self) -> None:
        now = self._clock()
        while select.select([self.fd], [], [], 0.0)[0]:
            data = os.read(self.fd, 64)
            if not data:
                break
            if any(k in data for k in RELEASE_KEYS):
                self._released = True
            if self._first is None or (not self._armed and now - self._first > self.arm_s):
                self._first = now
            elif not self._armed:
                self._armed = True
            self._last = now

    def held(self) -> bool:
        """True while the key is held (armed, and an event within ``release_s``); once
        released it stays released."""
        if self._released:
            return False
        self._drain()
        if self._released:
            return False
        if self._armed and self._last is not None and self._clock() - self._last > self.release_s:
            self._released = True
            return False
        return self._armed

    def wait_until_held(self, timeout_s: float = 10.0) -> bool:
        """Wait (on the wall clock) for the hold to arm; False when it did not in time."""
        deadline = self._clock() + timeout_s
        while self._clock() < deadline:
            if self.held():
                return True
            if self._released:
                return False
            time.sleep(0.01)
        return False
