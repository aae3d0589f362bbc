"""The launcher's lower priority for a child (gcs_tools.commands.stack.lower_priority): set on a
real process right after it starts, inherited by the threads it creates later, and its autogroup's
too where the kernel has autogroups."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcs_tools.commands.stack import lower_priority

CHILD = """
import os, sys, threading, time
sys.stdin.readline()                      # started; the parent has set our priority by now
out = {}
def worker():
    out["thread"] = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
t = threading.Thread(target=worker); t.start(); t.join()
print(os.getpriority(os.PRIO_PROCESS, 0), out["thread"], flush=True)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux scheduling")
def test_a_started_child_and_its_later_threads_get_the_niceness() -> None:
    proc = subprocess.Popen([sys.executable, "-c", CHILD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        assert lower_priority(proc.pid, 19)
        ag = Path(f"/proc/{proc.pid}/autogroup")
        if ag.exists() and Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1":
            assert ag.read_text().split()[-1] == "19"      # "/autogroup-N nice 19"
        out, _ = proc.communicate("go\n", timeout=20)
    finally:
        proc.kill()
    main_nice, thread_nice = (int(v) for v in out.split())
    assert (main_nice, thread_nice) == (19, 19)


def test_a_process_that_is_gone_is_reported_not_raised() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    assert lower_priority(proc.pid, 19) is False or os.path.exists(f"/proc/{proc.pid}")
