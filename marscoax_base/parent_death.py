"""Children never outlive their parent (design §8), even when it dies by SIGKILL (its
clean-up never runs then): :func:`parent_death_guard` is a ``subprocess.Popen`` ``preexec_fn``
that asks the kernel (Linux ``prctl(PR_SET_PDEATHSIG)``) to signal the child when the parent
dies. Used by ``gcs_tools.commands.stack`` (demo, campaign replay) and the test harness.
A child that was not started by us (the campaign's Dask workers, spawned by distributed) calls
:func:`die_with_parent` itself as soon as it runs.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

PR_SET_PDEATHSIG = 1  # linux/prctl.h


def parent_death_guard(sig: int = signal.SIGTERM) -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child get ``sig`` when this process dies (None off Linux).

    The kernel ties the signal to the thread that forks: call ``Popen`` from a thread that
    lives as long as the children (the main thread). A parent that died between fork and
    prctl is caught by the ``getppid`` check. libc is loaded here, before the fork, so the
    child runs no import."""
    if not sys.platform.startswith("linux"):
        return None
    parent = os.getpid()
    prctl = ctypes.CDLL(None, use_errno=True).prctl

    def guard() -> None:
        _signal_on_parent_death(prctl, sig, parent)

    return guard


def _signal_on_parent_death(prctl: Callable[..., int], sig: int, parent_pid: int) -> None:
    """In the child: ask for ``sig`` at the parent's death; exit now if it is already gone."""
    prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


def die_with_parent(parent_pid: int, sig: int = signal.SIGKILL) -> None:
    """In a child we did not fork ourselves: get ``sig`` when the parent dies, and exit now if
    ``parent_pid`` is already gone (no-op off Linux)."""
    if not sys.platform.startswith("linux"):
        return
    _signal_on_parent_death(ctypes.CDLL(None, use_errno=True).prctl, sig, parent_pid)
