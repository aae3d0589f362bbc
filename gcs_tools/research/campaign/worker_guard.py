"""Dask worker preload (``LocalCluster(preload=[...])``): an embedded campaign's workers die with
the campaign process, even when it is SIGKILLed (design §8).

distributed's own parent-alive check only stops a worker once the worker is fully running, and a
busy machine delayed it past the test's bound; the kernel's parent-death signal does not wait.
The campaign puts its pid in ``MARSCOAX_CAMPAIGN_PID`` before it starts the cluster.
"""

from __future__ import annotations

import os
from typing import Any

from marscoax_base.parent_death import die_with_parent

PARENT_ENV = "MARSCOAX_CAMPAIGN_PID"


def dask_setup(worker: Any) -> None:  # distributed's preload hook
    parent = os.environ.get(PARENT_ENV)
    if parent is not None and parent.isdigit():
        die_with_parent(int(parent))
