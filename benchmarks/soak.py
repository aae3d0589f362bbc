"""Soak: N vehicles in lockstep fly H.3 again and again with Zenoh on and one logger recording all.

Per vehicle i (instances ``--first-instance`` .. +N-1): a sim/autopilot pair flies the 50 s H.3
(paper mode, lockstep, Zenoh on: the autopilot listens on tcp/127.0.0.1:7450+i) and exits;
the next pair starts, until ``--sim-minutes`` of simulated flight per vehicle. With
``--flight-s`` > 50 one pair flies that long instead (H.3, then holding its end point) and is
stopped with SIGTERM after the sim's ``--duration-s``. One ``python -m gcs_tools.flightlog.logger`` with
every ``--instance`` logs all vehicles for the whole soak.

Reports (a table, then one JSON line): RSS (VmRSS from /proc/PID/status) of every process at
start and end, HIL message loss (sim resends, autopilot hil_link rx_seq_gaps), the IAE spread
over each vehicle's flights (lockstep: it should be one value), tracebacks, and whether every
MCAP log opens with the indexed reader (``python -m gcs_tools.cli log summary LOG --json``).
Not in CI: it takes minutes::

    python benchmarks/soak.py                          # 10 vehicles x 10 sim minutes
    python benchmarks/soak.py --vehicles 3 --sim-minutes 1.67
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.integration.harness import PY, Procs  # noqa: E402

SIM_LINE = re.compile(r"stopped at t=([\d.]+)s frames=(\d+) resends=(\d+)")
H3_S = 50.0


def cpu_s(pid: int) -> float | None:
    """user + system CPU seconds of ``pid`` (None once it has exited)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def rss_kib(pid: int) -> int | None:
    """VmRSS of ``pid`` in KiB (None once it has exited)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


@dataclass(slots=True)
class RssTrack:
    """First and last VmRSS seen for one process (sampled by :class:`Sampler`)."""

    name: str
    pid: int
    settle_s: float = 2.0           # "start" = the first sample after imports and sockets are up
    t0: float = field(default_factory=time.monotonic)
    first_kib: int | None = None
    last_kib: int | None = None
    max_kib: int = 0
    history: list[tuple[float, int]] = field(default_factory=list)  # (s since start, KiB) every history_s
    history_s: float = 30.0
    cpu_s: float = 0.0

    def sample(self) -> None:
        v = rss_kib(self.pid)
        c = cpu_s(self.pid)
        if c is not None:
            self.cpu_s = c
        if v is None or time.monotonic() - self.t0 < self.settle_s:
            return
        if self.first_kib is None:
            self.first_kib = v
        self.last_kib = v
        self.max_kib = max(self.max_kib, v)
        age = time.monotonic() - self.t0
        if not self.history or age - self.history[-1][0] >= self.history_s:
            self.history.append((round(age, 1), v))


class Sampler:
    """Samples every tracked process every ``period_s`` in a thread."""

    def __init__(self, period_s: float = 0.2) -> None:
        self.period_s = period_s
        self.tracks: list[RssTrack] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def track(self, name: str, p: subprocess.Popen[bytes]) -> RssTrack:
        t = RssTrack(name, p.pid)
        t.sample()
        with self._lock:
            self.tracks.append(t)
        return t

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            with self._lock:
                tracks = list(self.tracks)
            for t in tracks:
                t.sample()

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)


@dataclass(slots=True)
class VehicleResult:
    instance: int
    flights: int = 0
    sim_s: float = 0.0
    resends: int = 0
    seq_gaps: int = 0
    iae: list[float] = field(default_factory=list)
    max_tilt_deg: float = 0.0
    faults: int = 0
    errors: list[str] = field(default_factory=list)
    ap_rss: list[tuple[int | None, int | None]] = field(default_factory=list)
    sim_rss: list[tuple[int | None, int | None]] = field(default_factory=list)
    zenoh_dropped: int = 0
    pacing_wait_s: float = 0.0
    pacing_stalls: int = 0


def _wait(p: subprocess.Popen[bytes], timeout_s: float) -> int | None:
    try:
        return p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        return None


def fly_vehicle(procs: Procs, sampler: Sampler, inst: int, sim_s_target: float, flight_s: float,
                res: VehicleResult, lock: threading.Lock) -> None:
    k = 0
    while res.sim_s < sim_s_target - 1e-6 and not res.errors:
        tag = f"{inst}-{k}"
        with lock:  # Procs is not thread-safe
            sim = procs.start(f"sitl-{tag}", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1",
                                              "--gust", "paper", "--duration-s", f"{flight_s + 0.004:g}"])
            summary = procs.workdir / f"summary-{tag}.json"
            args = ["-m", "autopilot", "--instance", str(inst), "--paper", "h3", "--summary", str(summary),
                    "--wait-logger-s", "30"]
            if flight_s <= H3_S:
                args.append("--exit-when-done")
            ap = procs.start(f"autopilot-{tag}", args)
        ts, ta = sampler.track(f"sitl-{tag}", sim), sampler.track(f"autopilot-{tag}", ap)
        # a lockstep autopilot waits for a logger that falls behind, so a flight may take longer
        # than real time on a loaded machine; only a flight that never ends is an error
        if _wait(sim, 60 + 10 * flight_s) != 0:
            res.errors.append(f"flight {k}: sim rc {sim.poll()}")
        if flight_s > H3_S and ap.poll() is None:
            os.killpg(ap.pid, signal.SIGTERM)
        if _wait(ap, 30) != 0:
            res.errors.append(f"flight {k}: autopilot rc {ap.poll()}")
        with lock:
            sim_log, ap_log = procs.log(f"sitl-{tag}"), procs.log(f"autopilot-{tag}")
        for name, text in ((f"sitl-{tag}", sim_log), (f"autopilot-{tag}", ap_log)):
            if "Traceback" in text:
                res.errors.append(f"{name}: traceback")
        m = SIM_LINE.search(sim_log)
        if m is None or not summary.exists():
            res.errors.append(f"flight {k}: no counters")
            break
        s = json.loads(summary.read_text())
        res.flights += 1
        res.sim_s += float(m.group(1))
        res.resends += int(m.group(3))
        res.seq_gaps += int(s["hil_link"]["rx_seq_gaps"])
        res.iae.append(float(s["iae_m_s"]))
        res.max_tilt_deg = max(res.max_tilt_deg, float(s["max_tilt_deg"]))
        res.faults += int(s["controller_faults"])
        z = s.get("zenoh") or {}
        res.zenoh_dropped += sum(int(v or 0) for key, v in z.items() if key.startswith("dropped_"))
        pacing = s.get("log_pacing") or {}
        res.pacing_wait_s += float(pacing.get("wait_s") or 0.0)
        res.pacing_stalls += int(pacing.get("stalls") or 0)
        res.ap_rss.append((ta.first_kib, ta.last_kib))
        res.sim_rss.append((ts.first_kib, ts.last_kib))
        k += 1


def log_opens(path: Path) -> tuple[bool, dict | str]:
    """Whether ``marscoax log summary LOG --json`` opens the log; its summary, or the error."""
    r = subprocess.run([PY, "-m", "gcs_tools.cli", "log", "summary", str(path), "--json"], capture_output=True,
                       text=True, timeout=300, cwd=ROOT)
    if r.returncode != 0:
        return False, (r.stderr or r.stdout).strip().splitlines()[-1:][0] if (r.stderr or r.stdout) else "rc!=0"
    try:
        body = json.loads(r.stdout)
    except json.JSONDecodeError:
        return False, "not JSON"
    return True, body if isinstance(body, dict) else {}


def log_report(checks: dict[str, tuple[bool, dict | str]]) -> list[str]:
    """One line per vehicle (the logger writes one file per autopilot process)."""
    by_sysid: dict[str, list[tuple[bool, dict | str]]] = {}
    for name, check in checks.items():
        by_sysid.setdefault(name.split("-")[1], []).append(check)
    lines = []
    for sysid, items in sorted(by_sysid.items(), key=lambda kv: int(kv[0][3:])):
        ok = [b for good, b in items if good and isinstance(b, dict)]
        bad = [b for good, b in items if not good]
        lost = sum(sum((b.get("lost_batches") or {}).values()) for b in ok)
        messages = sum(b.get("messages", 0) for b in ok)
        samples = sum(b.get("controller_samples", 0) for b in ok)
        bad_frames = sum(b.get("bad_frames", 0) for b in ok)
        longest = max((b.get("duration_s", 0) for b in ok), default=0)
        lines.append(f"logs {sysid}: {len(items)} files, {len(ok)} open with the indexed reader"
                     f"{'' if not bad else f', FAILING: {bad[:2]}'}; {messages} messages, {samples} controller "
                     f"samples, lost batches {lost}, bad frames {bad_frames}, longest {longest:.1f} s")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=10)
    p.add_argument("--first-instance", type=int, default=0)
    p.add_argument("--instances", default=None, help="comma-separated instance numbers (overrides the two above)")
    p.add_argument("--sim-minutes", type=float, default=10.0, help="simulated flight time per vehicle")
    p.add_argument("--flight-s", type=float, default=H3_S, help="sim seconds per sim/autopilot pair (>= 50)")
    p.add_argument("--logger-stop-timeout-s", type=float, default=600.0,
                   help="wait this long for the logger to drain its queue and close the files on SIGTERM")
    p.add_argument("--workdir", type=Path, default=None, help="keep logs here (default: a temporary dir)")
    a = p.parse_args(argv)
    insts = ([int(v) for v in a.instances.split(",")] if a.instances
             else list(range(a.first_instance, a.first_instance + a.vehicles)))
    a.vehicles = len(insts)
    tmp = None
    workdir = a.workdir
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="marscoax-soak-")
        workdir = Path(tmp.name)
    workdir.mkdir(parents=True, exist_ok=True)
    procs = Procs(workdir)
    results = {i: VehicleResult(i) for i in insts}
    lock = threading.Lock()
    t0 = time.monotonic()
    logger_track = None
    try:
        with Sampler() as sampler:
            logger = procs.start("logger", ["-m", "gcs_tools.flightlog.logger",
                                            *sum((["--instance", str(i)] for i in insts), []),
                                            "--out", str(workdir / "logs")])
            logger_track = sampler.track("logger", logger)
            time.sleep(1.0)
            threads = [threading.Thread(target=fly_vehicle, args=(procs, sampler, i, a.sim_minutes * 60.0,
                                                                  max(a.flight_s, H3_S), results[i], lock))
                       for i in insts]
            for th in threads:
                th.start()
            for th in threads:
                th.join()
            time.sleep(1.0)
            logger_track.sample()
            os.killpg(logger.pid, signal.SIGTERM)
            logger_rc = _wait(logger, a.logger_stop_timeout_s)
        wall_s = time.monotonic() - t0
        logs = sorted((workdir / "logs").glob("*.mcap"))
        log_checks = {lg.name: log_opens(lg) for lg in logs}
        logger_tb = "Traceback" in procs.log("logger")
    finally:
        procs.stop_all()
    print(f"soak: {a.vehicles} vehicles x {a.sim_minutes:g} sim min, flight {max(a.flight_s, H3_S):g} s, "
          f"wall {wall_s:.0f} s, workdir {workdir}")
    print(f"{'inst':>4} {'flights':>7} {'sim_s':>7} {'IAE min..max m*s':>22} {'tilt':>5} {'faults':>6} "
          f"{'resends':>7} {'seqgaps':>7} {'ap RSS first->last MiB':>23} {'sim RSS MiB':>13} "
          f"{'paced s':>7} {'stalls':>6} errors")
    for i, r in results.items():
        ap0 = r.ap_rss[0][0] if r.ap_rss else None
        ap1 = r.ap_rss[-1][1] if r.ap_rss else None
        si0 = r.sim_rss[0][0] if r.sim_rss else None
        si1 = r.sim_rss[-1][1] if r.sim_rss else None
        iae = f"{min(r.iae):.6f}..{max(r.iae):.6f}" if r.iae else "-"
        print(f"{i:>4} {r.flights:>7} {r.sim_s:>7.1f} {iae:>22} {r.max_tilt_deg:>5.1f} {r.faults:>6} "
              f"{r.resends:>7} {r.seq_gaps:>7} {_mib(ap0):>10} -> {_mib(ap1):<10} {_mib(si0):>5}->{_mib(si1):<6} "
              f"{r.pacing_wait_s:>7.1f} {r.pacing_stalls:>6} {'; '.join(r.errors) or '-'}")
    lt = logger_track
    print(f"logger: rc {logger_rc}, RSS {_mib(lt.first_kib if lt else None)} -> "
          f"{_mib(lt.last_kib if lt else None)} MiB (max {_mib(lt.max_kib if lt else None)}), traceback {logger_tb}")
    if lt:
        print(f"logger CPU {lt.cpu_s:.0f} s = {100 * lt.cpu_s / wall_s:.0f} % of one core over the soak")
        print("logger RSS MiB over time: " + ", ".join(f"{t:.0f}s {_mib(k)}" for t, k in lt.history))
    for line in log_report(log_checks):
        print(line)
    print(json.dumps({
        "vehicles": a.vehicles, "sim_minutes": a.sim_minutes, "wall_s": wall_s,
        "results": {i: {"flights": r.flights, "sim_s": r.sim_s, "iae_min": min(r.iae, default=None),
                        "iae_max": max(r.iae, default=None), "resends": r.resends, "seq_gaps": r.seq_gaps,
                        "faults": r.faults, "ap_rss_kib": r.ap_rss, "sim_rss_kib": r.sim_rss,
                        "zenoh_dropped": r.zenoh_dropped, "pacing_wait_s": r.pacing_wait_s,
                        "pacing_stalls": r.pacing_stalls, "errors": r.errors} for i, r in results.items()},
        "logger_rss_kib": [lt.first_kib, lt.last_kib, lt.max_kib] if lt else None,
        "logger_rss_history_kib": lt.history if lt else None,
        "logger_cpu_s": lt.cpu_s if lt else None,
        "logs": {n: ok for n, (ok, _i) in log_checks.items()}}))
    if tmp is not None:
        tmp.cleanup()
    ok = all(not r.errors for r in results.values()) and all(ok for ok, _ in log_checks.values()) and bool(logs)
    return 0 if ok else 1


def _mib(kib: int | None) -> str:
    return "-" if kib is None else f"{kib / 1024:.1f}"


if __name__ == "__main__":
    sys.exit(main())
