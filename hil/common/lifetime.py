"""Child processes that end with their parent: no process outlives the command that
started it, even when that command is killed outright (SIGKILL) and runs no clean-up.

:func:`die_with_parent` asks the kernel (Linux ``prctl(PR_SET_PDEATHSIG)``) to send a signal
to this process when its parent ends; a ``hil`` command started as the child of another
(:data:`PARENT_ENV` in its environment names the parent's pid) calls it at its start
(:func:`die_with_parent_if_asked`). Elsewhere (not Linux) nothing changes.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal

#: environment variable: the pid of the process this child must not outlive
PARENT_ENV = "SWING_HIL_EXIT_WITH_PARENT"
#: Linux prctl(2) option: the signal this process gets when its parent ends
PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM) -> bool:
    """Have the kernel send ``sig`` to this process when its parent ends (the kernel
    follows the parent's *thread* that started this process). Sends it at once when
    ``parent_pid`` is already gone (this process was re-parented meanwhile). False where
    the call is not available."""
    done = False
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        done = libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    if os.getppid() != parent_pid:
        os.kill(os.getpid(), sig)
    return done


def child_env(env: dict[str, str] | None = None) -> dict[str, str]:
    """The environment for a child that must end with this process (see the module doc)."""
    return {**(os.environ if env is None else env), PARENT_ENV: str(os.getpid())}


def die_with_parent_if_asked(sig: int = signal.SIGTERM) -> bool:
    """:func:`die_with_parent` when :data:`PARENT_ENV` names this process's parent."""
    text = os.environ.pop(PARENT_ENV, "")  # not inherited by this process's own children
    if not text.isdigit():
        return False
    return die_with_parent(int(text), sig)
