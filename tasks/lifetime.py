"""Processes that die with the process that started them (Linux `prctl(PR_SET_PDEATHSIG)`), so a killed pipeline,
even one killed with SIGKILL, leaves no server, `dvc repro` or stage behind. Stdlib only: the stage client uses it.

The kernel sends the signal when the *thread* that forked the process ends; the pipeline starts its children from
its main thread or from the task runner's worker threads, which live as long as the flow run.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1
_prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None


def die_with_parent(signum: int = signal.SIGTERM) -> None:
    """Have the kernel send `signum` to this process when its parent dies (a no-op off Linux); if the parent died
    while this was being set, send it now."""
    if _prctl is None:
        return
    parent = os.getppid()
    _prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)
    if os.getppid() != parent:
        os.kill(os.getpid(), signum)


def terminated_with_parent(signum: int = signal.SIGTERM) -> dict:
    """subprocess.Popen options for a child that gets `signum` when the calling thread's process dies."""
    return {"preexec_fn": lambda: _prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0)} if _prctl else {}
