"""Process helpers of the tests that check no process outlives its command."""

from __future__ import annotations

import time


def process_gone(pid: int, within_s: float) -> bool:
    """True once process ``pid`` has ended (a zombie waiting for its reaper counts as ended)
    within ``within_s`` seconds."""
    import psutil

    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False
