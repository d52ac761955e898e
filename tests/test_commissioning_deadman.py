"""The dead-man hold on a real terminal: a pseudo-terminal whose keys a thread types.

Wall clock: the hold is released by the absence of key events for ``release_s``.
"""

from __future__ import annotations

import os
import pty
import threading
import time

import pytest

from rehabpm.commissioning import KeyHold, NoTerminalError


def typing(fd: int, key: bytes, rate_hz: float, duration_s: float) -> threading.Thread:
    """A thread that types ``key`` ``rate_hz`` times a second for ``duration_s`` (a held key)."""

    def run() -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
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
            keys = typing(master, b" ", 30.0, 0.5)
            assert hold.wait_until_held(timeout_s=1.0)
            os.write(master, b"q")
            time.sleep(0.02)
            assert not hold.held()
            keys.join()
            assert not hold.held()  # the key still repeating does not bring it back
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
