"""Process helpers of the tests that check no process outlives its command."""

from __future__ import annotations

import subprocess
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


def stop(proc: subprocess.Popen, timeout_s: float) -> int:
    """``proc`` sent SIGTERM and waited for, killed when it takes longer than ``timeout_s``
    seconds; returns its exit code."""
    proc.terminate()
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()
