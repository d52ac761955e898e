"""The dead-man hold on a real terminal: a pseudo-terminal whose keys a thread types.

Wall clock: the hold is released by the absence of key events for ``release_s``.

Still timed (why the module runs alone, ``WALL_CLOCK_MODULES``), as the hold's promise:
letting go releases it within ``release_s`` (0.2 s) + 50 ms of the last key, and a key
repeated every 33 ms keeps it held (a stall of the typing thread or of the hold's reader
longer than 0.17 s would release it). "q" releases it while the key still repeats: the
test waits for that release (bounded at 5 s), not a fixed 20 ms.
"""

from __future__ import annotations

import os
import pty
import threading
import time

import pytest

from rehabpm.commissioning import KeyHold, NoTerminalError


def typing(
    fd: int, key: bytes, rate_hz: float, duration_s: float, stop: threading.Event | None = None
) -> threading.Thread:
    """A thread that types ``key`` ``rate_hz`` times a second for ``duration_s`` (a held key),
    or until ``stop`` is set."""

    def run() -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end and not (stop is not None and stop.is_set()):
            os.write(fd, key)
            time.sleep(1.0 / rate_hz)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def test_a_held_key_holds_and_letting_go_releases_within_the_release_time() -> None:
    master, slave = pty.openpty()
    try:
        with KeyHold(slave, release_s=0.2) as hold:
            assert not hold.held()  # nothing typed: not armed
            os.write(master, b" ")  # a single tap never arms it
            time.sleep(0.05)
            assert not hold.held()
            keys = typing(master, b" ", 30.0, 0.6)  # held: the terminal repeats it
            assert hold.wait_until_held(timeout_s=1.0)
            while keys.is_alive():
                assert hold.held()
                time.sleep(0.01)
            let_go = time.monotonic()
            while hold.held():
                time.sleep(0.005)
            released_after = time.monotonic() - let_go
            assert released_after < 0.2 + 0.05
            typing(master, b" ", 30.0, 0.2).join()
            assert not hold.held()  # once released it stays released
    finally:
        os.close(master)
        os.close(slave)


def test_q_releases_at_once_and_a_pipe_is_no_terminal() -> None:
    master, slave = pty.openpty()
    try:
        with KeyHold(slave) as hold:
            stop = threading.Event()
            keys = typing(master, b" ", 30.0, 30.0, stop)
            assert hold.wait_until_held(timeout_s=5.0)
            os.write(master, b"q")
            deadline = time.monotonic() + 5.0
            while hold.held():
                assert time.monotonic() < deadline, "q did not release the hold"
                time.sleep(0.002)
            # Released while the key still repeats (every 33 ms): by the q, not by silence.
            time.sleep(0.3)  # longer than release_s: the repeating key does not bring it back
            assert keys.is_alive() and not hold.held()
            stop.set()
            keys.join()
            assert not hold.held()
    finally:
        os.close(master)
        os.close(slave)
    read, write = os.pipe()
    try:
        with pytest.raises(NoTerminalError, match="not one"):
            KeyHold(read)
    finally:
        os.close(read)
        os.close(write)
