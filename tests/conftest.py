"""Helpers shared by the test modules."""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Callable


def kill_when(
    cmd: list[str], ready: Callable[[], bool], timeout: float, settle: float = 0.0
) -> None:
    """Start ``cmd``, SIGKILL it once ``ready()`` holds (or after ``timeout`` s), reap it.

    ``settle`` s pass between ``ready()`` and the kill.
    """
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + timeout
        while time.time() < deadline and not ready():
            time.sleep(0.05)
        time.sleep(settle)
        p.send_signal(signal.SIGKILL)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
