"""Test harness for real processes: ephemeral instance numbers, logs printed on failure, cleanup."""

from __future__ import annotations

import math
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from marscoax_base.parent_death import parent_death_guard
from marscoax_base.wire import MAX_INSTANCE, api_port, autopilot_hil_port, ground_port, hil_port, zenoh_port

PY = sys.executable


def _port_free(port: int, kind: socket.SocketKind) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


# When each instance number was last handed out in this test process (monotonic s): a reused
# number gets the stray datagrams of the previous test's peers (a ground station's last heartbeat
# arriving late counted as one extra valid ground message in the fuzz accounting), so numbers
# never handed out come first, then the longest unused.
_ISSUED_AT: dict[int, float] = {}


# Instances 90..MAX_INSTANCE stay out of the pool: a few tests name a fixed one (97 for the
# bind-failure message). Instance 10 stays out too: its API port 14540+10 is the GCS port 14550
# every vehicle sends to, so a test's client there hears (and pymavlink's udpin answers) the
# vehicles of the tests running beside it (a MAVProxy test uploaded its mission to another
# test's signing vehicle that way).
POOL = range(11, MAX_INSTANCE - 9)


def _worker_instances() -> range:
    """This process's share of the pool: under pytest-xdist each worker gets its own slice, so two
    workers never pick the same instance between a port check and the bind."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if not worker.startswith("gw") or count <= 1:
        return POOL
    span = len(POOL) // count
    k = int(worker[2:]) % count
    return range(POOL.start + k * span, POOL.start + (k + 1) * span)


def free_instances(n: int = 1) -> list[int]:
    """``n`` instance numbers of this worker's share of :data:`POOL` whose HIL (sim and autopilot),
    ground, API and Zenoh ports are all free, least recently handed out first."""
    candidates = list(_worker_instances())
    random.shuffle(candidates)
    candidates.sort(key=lambda i: _ISSUED_AT.get(i, -math.inf))
    out: list[int] = []
    for i in candidates:
        udp = (hil_port(i), autopilot_hil_port(i), ground_port(i), api_port(i))
        if (all(_port_free(p, socket.SOCK_DGRAM) for p in udp)
                and _port_free(zenoh_port(i), socket.SOCK_STREAM)):
            out.append(i)
            if len(out) == n:
                now = time.monotonic()
                _ISSUED_AT.update(dict.fromkeys(out, now))
                return out
    raise RuntimeError("no free instance numbers")


class Procs:
    """Started processes with their logs in files; ``dump()`` prints them all. Each child gets
    SIGTERM when the test process dies, even by SIGKILL (``parent_death_guard``)."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.procs: list[tuple[str, subprocess.Popen[bytes], Path]] = []

    def start(self, name: str, args: Sequence[str], env: dict[str, str] | None = None) -> subprocess.Popen[bytes]:
        log = self.workdir / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 - closed with the process
        full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        p = subprocess.Popen([PY, *args], stdout=fh, stderr=subprocess.STDOUT, env=full_env,
                             cwd=self.workdir, start_new_session=True, preexec_fn=parent_death_guard())
        fh.close()
        self.procs.append((name, p, log))
        return p

    def log(self, name: str) -> str:
        for n, _p, path in self.procs:
            if n == name:
                return path.read_text(errors="replace")
        raise KeyError(name)

    def dump(self) -> str:
        parts = []
        for name, p, path in self.procs:
            parts.append(f"----- {name} (rc={p.poll()}) -----\n{path.read_text(errors='replace')[-6000:]}")
        return "\n".join(parts)

    def stop_all(self, timeout_s: float = 5.0) -> None:
        for _n, p, _l in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout_s
        for _n, p, _l in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()


@contextmanager
def processes(workdir: Path | None = None) -> Iterator[Procs]:
    """Yield a Procs; on any failure print every child's log; always stop them."""
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="marscoax-test-")
        workdir = Path(tmp.name)
    procs = Procs(workdir)
    try:
        yield procs
    except BaseException:
        print(procs.dump(), file=sys.stderr)
        raise
    finally:
        procs.stop_all()
        if tmp is not None:
            tmp.cleanup()


def interruptible() -> None:
    """``preexec_fn`` for a child a test will Ctrl-C: SIGINT back to its default action. A suite
    started as a background job (``cmd &`` from a non-interactive shell) inherits SIGINT ignored,
    and a Python that starts with it ignored never raises KeyboardInterrupt: the signal the test
    sends would do nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_line(procs: Procs, name: str, text: str, timeout_s: float) -> float:
    """Seconds until ``text`` appears in ``name``'s log (AssertionError after ``timeout_s``)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if text in procs.log(name):
            return time.monotonic() - t0
        time.sleep(0.01)
    raise AssertionError(f"{name}: {text!r} not logged within {timeout_s}s")


def wait_until(cond: Callable[[], object], timeout_s: float, what: str) -> None:
    """Poll ``cond`` until it is true (AssertionError naming ``what`` after ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def wait_exit(p: subprocess.Popen[bytes], timeout_s: float) -> int:
    try:
        return p.wait(timeout_s)
    except subprocess.TimeoutExpired as exc:
        raise AssertionError(f"process {p.args} did not finish within {timeout_s}s") from exc


def run_mavproxy(master: str, state_dir: Path, commands: Sequence[tuple[str, float]],
                 startup_s: float = 4.0) -> str:
    """Drive a real MAVProxy through its console: wait ``startup_s`` (heartbeat seen, its MAVFTP
    attempt timed out), type each command and wait its pause; return everything it printed.
    Skips the test when mavproxy.py is not installed."""
    import shutil

    import pytest

    exe = shutil.which("mavproxy.py", path=os.path.dirname(sys.executable))
    if exe is None:
        pytest.skip("mavproxy.py not installed")
    mp = subprocess.Popen([exe, f"--master={master}", f"--state-basedir={state_dir}"], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                          cwd=state_dir)
    try:
        time.sleep(startup_s)
        for cmd, pause_s in commands:
            assert mp.stdin is not None
            mp.stdin.write(cmd + "\n")
            mp.stdin.flush()
            time.sleep(pause_s)
    finally:
        mp.terminate()
        try:
            out, _ = mp.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            mp.kill()
            out, _ = mp.communicate()
    return out
