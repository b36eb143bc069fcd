"""Helpers for tests that drive a real subprocess and kill it part-way (resume and no-orphan tests)."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable


def wait_until(
    proc: subprocess.Popen,
    ready: Callable[[], bool],
    what: str,
    never: str,
    *,
    timeout: float = 60.0,
    poll: float = 0.02,
) -> None:
    """Wait until ``ready()`` while ``proc`` is still running.

    Fails with "the {what} finished before it could be killed" if the process ends first, and with
    "the {what} {never}" after ``timeout`` seconds.
    """
    deadline = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, f"the {what} finished before it could be killed"
        assert time.monotonic() < deadline, f"the {what} {never}"
        time.sleep(poll)
