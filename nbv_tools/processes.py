"""Ending a child process that runs in a session of its own (``start_new_session=True``)."""
from __future__ import annotations

import os
import signal
import subprocess


def end_session(proc: subprocess.Popen, grace: float = 0.0) -> int | None:
    """SIGINT the child's process group and wait up to ``grace`` [s] (skipped when 0), then
    SIGKILL the group (the child and anything it started) and reap the child; its exit status.
    """
    if grace > 0 and proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout=grace)
        except (ProcessLookupError, PermissionError, subprocess.TimeoutExpired):
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        pass
    return proc.returncode
