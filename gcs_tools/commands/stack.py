"""Start and stop a whole vehicle stack (sim, autopilot, logger) as real subprocesses.

Used by ``marscoax demo``. Every child writes its output to a log file next to the flight
log, so a crashed process leaves something readable; ``stop()`` always runs (also on
Ctrl-C or an exception) and escalates SIGTERM to SIGKILL after a grace period.

Children never outlive this process (design §8): each is started with
``marscoax_base.parent_death.parent_death_guard``, so even a SIGKILL of the parent (a CI timeout, the OOM killer),
which runs none of our clean-up, makes the kernel send the child SIGTERM (its clean stop: the
logger closes its file, the autopilot writes its summary).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from marscoax_base.parent_death import parent_death_guard


class StackError(RuntimeError):
    """A stack process failed to start or died (the message names it and its log)."""


def lower_priority(pid: int, nice: int) -> bool:
    """Give process ``pid`` (just started: its threads are yet to come, and inherit it) the
    niceness ``nice``, and its autogroup too: every child starts its own session, and where the
    kernel groups sessions (``sched_autogroup_enabled``) a process's niceness counts only inside
    its group. False where neither could be set (not Linux, not permitted)."""
    ok = False
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
        ok = True
    except (AttributeError, OSError):
        pass
    try:
        with open(f"/proc/{pid}/autogroup", "w") as fh:
            fh.write(str(nice))
        ok = True
    except OSError:
        pass
    return ok


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path

    def tail(self, n_chars: int = 3000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n_chars:]
        except OSError:
            return ""


@dataclass
class Stack:
    """Processes of one vehicle instance; a context manager that always cleans up."""

    instance: int
    run_dir: Path
    children: list[Child] = field(default_factory=list)

    def start(self, name: str, module: str, args: list[str], nice: int | None = None) -> Child:
        """Start ``python -m module args``; ``nice``: its scheduling niceness (see ``lower_priority``)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.run_dir / f"{name}.log"
        with open(log_path, "wb") as fh:
            proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=fh, stderr=subprocess.STDOUT,
                                    env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True,
                                    preexec_fn=parent_death_guard())
        if nice is not None:
            lower_priority(proc.pid, nice)
        child = Child(name, proc, log_path)
        self.children.append(child)
        return child

    def check_alive(self, allow_exited: tuple[str, ...] = ()) -> None:
        for c in self.children:
            rc = c.proc.poll()
            if rc is not None and c.name not in allow_exited:
                raise StackError(f"{c.name} exited with code {rc}; its log ({c.log_path}):\n{c.tail()}")

    def wait_for_line(self, child: Child, needle: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in child.tail(20000).splitlines():
                if needle in line:
                    return line
            if child.proc.poll() is not None:
                break
            time.sleep(0.05)
        raise StackError(f"{child.name} did not print {needle!r} within {timeout_s:g}s; its log:\n{child.tail()}")

    def stop_child(self, child: Child, grace_s: float = 5.0) -> int | None:
        if child.proc.poll() is None:
            try:
                os.killpg(child.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                child.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(child.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                child.proc.wait()
        return child.proc.returncode

    def stop(self) -> None:
        # autopilot first (writes its summary), then logger (closes the file), then the rest
        order = sorted(self.children, key=lambda c: {"autopilot": 0, "logger": 1}.get(c.name, 2))
        for c in order:
            self.stop_child(c)

    def __enter__(self) -> Stack:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()
