"""A loopback flood against a flight: what it costs and whether it changes anything (issue 12).

One socket sends hostile datagrams (random bytes, bad-CRC MAVLink v1/v2 frames, right-sysid
HIL_ACTUATOR_CONTROLS / HEARTBEAT / ODOMETRY / COMMAND_LONG: tests/integration/
test_lockstep_repro.py::_hostile) as fast as one Python sender can, round robin to the sim's HIL
port, the autopilot's HIL socket and its ground port, while the first ``--flight-s`` of H.3 fly.
Prints, as JSON, per run: wall time, the CPU seconds of the sim and the autopilot, the sim's
exit counters (late periods in real time), the IAE, and any "silent" failsafe line::

    python benchmarks/flood.py                        # lockstep: clean, then flooded from before start-up
    python benchmarks/flood.py --realtime --speed 4   # real time x4: late periods clean vs flooded
    python benchmarks/flood.py --after-link --targets sim,ap_hil --code /path/to/other/tree
        # the HIL sockets' flood cost against another checkout (flood starts once the link is up)
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.integration.harness import free_instances, processes, wait_exit, wait_line  # noqa: E402
from tests.integration.test_lockstep_repro import Flood, _hostile  # noqa: E402

AP_LINE = re.compile(r"from UDP port (\d+); ground link on [\d.]+:(\d+)")
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) * TICK_S


def fly(inst: int, flood: bool, a: argparse.Namespace) -> dict[str, Any]:
    env = {"PYTHONPATH": str(a.code)} if a.code else None
    sim_args = ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1", "--gust", "paper",
                "--duration-s", str(a.flight_s + 0.004)]
    if a.realtime:
        sim_args += ["--realtime", "--speed", str(a.speed)]
    ports = {"sim": 4560 + inst, "ap_hil": 4660 + inst, "ground": 18570 + inst}
    names = a.targets.split(",")
    targets = [("127.0.0.1", ports[n]) for n in names]
    hostile = _hostile(inst + 1, random.Random(a.seed))
    with processes() as procs:
        fl = Flood(targets, hostile) if flood and not a.after_link else None
        if fl:
            fl.__enter__()
            time.sleep(0.5)
        try:
            t0 = time.monotonic()
            sim = procs.start("sitl", sim_args, env=env)
            wait_line(procs, "sitl", "listening on UDP", 20)
            summary = procs.workdir / "summary.json"
            ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3",
                                           "--no-zenoh", "--summary", str(summary)], env=env)
            if flood and a.after_link:
                wait_line(procs, "autopilot", "simulator link up", 30)
                m = AP_LINE.search(procs.log("autopilot"))
                assert m is not None
                if "ap_hil" in names:  # another tree's HIL socket may be ephemeral
                    targets[names.index("ap_hil")] = ("127.0.0.1", int(m.group(1)))
                fl = Flood(targets, hostile).__enter__()
            cpu = {"sim": 0.0, "autopilot": 0.0}
            while sim.poll() is None and time.monotonic() - t0 < a.timeout_s:
                for name, p in (("sim", sim), ("autopilot", ap)):
                    c = _cpu_s(p.pid)
                    if c is not None:
                        cpu[name] = c
                time.sleep(0.05)
            wall_s = time.monotonic() - t0
            finished = sim.poll() == 0
            if not finished:
                os.killpg(sim.pid, signal.SIGTERM)
                wait_exit(sim, 10)
            os.killpg(ap.pid, signal.SIGTERM)
            wait_exit(ap, 20)
        finally:
            if fl:
                fl.__exit__()
        s = json.loads(summary.read_text()) if summary.exists() else {}
        line = procs.log("sitl").split("stopped at t=")[-1].splitlines()[0]
        counters = {k: v for k, v in (kv.split("=") for kv in line.split()[1:])}
        logs = procs.log("sitl") + procs.log("autopilot")
    frames = int(counters.get("frames", 0))
    late = int(counters.get("late", 0))
    return {"flood": flood, "finished": finished, "sim_t_s": float(line.split("s")[0]), "wall_s": wall_s,
            "cpu_s": cpu, "flood_sent": fl.sent if fl else 0, "flood_rate_hz": fl.rate_hz if fl else 0.0,
            "iae_m_s": s.get("iae_m_s"), "flight_steps": s.get("flight_steps"),
            "late_pct": 100.0 * late / frames if frames else None, "sim": counters,
            "silent_lines": sum(logs.count(t) for t in ("silent", "thrust cut"))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--flight-s", type=float, default=10.0, help="fly the first S sim seconds of H.3")
    p.add_argument("--realtime", action="store_true")
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--after-link", action="store_true", help="start the flood once the HIL link is up")
    p.add_argument("--code", type=Path, default=None, help="run the processes from this tree (PYTHONPATH)")
    p.add_argument("--seed", type=int, default=12)
    p.add_argument("--targets", default="sim,ap_hil,ground", help="comma-separated: sim, ap_hil, ground")
    p.add_argument("--timeout-s", type=float, default=120.0)
    a = p.parse_args(argv)
    (inst,) = free_instances(1)
    clean = fly(inst, False, a)
    flooded = fly(inst, True, a)
    print(json.dumps({"clean": clean, "flooded": flooded,
                      "iae_identical": clean["iae_m_s"] == flooded["iae_m_s"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
