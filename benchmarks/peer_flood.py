"""Peer flood on the ground link during an H.3 flight (issue 13, finding 1).

A flooder thread sends one valid, unsigned GCS HEARTBEAT from a *fresh* UDP source port
(a new socket each time) to the autopilot's ground port (18570+N), ``--rate`` times per
wall second, for the whole flight. Each such address is a would-be telemetry peer. The
same H.3 flight (``--paper h3``, paper gusts, from (3, 0, 1)) is flown without and with
the flood, with signing off and on (``--signing-key``: the flood's HEARTBEATs are in the
unsigned read-only set, so they still get through), in lockstep (the IAE must be
bit-identical) and in real time (the sim counts *late* periods: periods flown with an
older command because the autopilot's answer came after the period's deadline). Prints
JSON; ratios are measured in the same run::

    python benchmarks/peer_flood.py [--rate 100] [--duration-s 30] [--instance 42] [--modes lockstep,realtime]
    python benchmarks/peer_flood.py --micro 1000    # bookkeeping cost only, old or new tree
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.integration.harness import Procs, free_instances, processes  # noqa: E402

SIM_STOP = re.compile(r"stopped at t=([\d.]+)s frames=(\d+) .* late=(\d+) .* hard_landings=(\d+)")
PASSPHRASE = "peer-flood-bench"


class Flooder:
    """Unsigned GCS HEARTBEATs, each from a new source port, at ``rate_hz`` (wall)."""

    def __init__(self, port: int, rate_hz: float) -> None:
        self.port = port
        self.rate_hz = rate_hz
        self.sent = 0
        self.addresses: set[int] = set()
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Flooder:
        self._th.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._th.join(5.0)

    def _run(self) -> None:
        mav = mavlink2.MAVLink(None, 255, 190)
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            hb = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.bind(("127.0.0.1", 0))
                self.addresses.add(s.getsockname()[1])
                try:
                    s.sendto(hb, ("127.0.0.1", self.port))
                    self.sent += 1
                except OSError:
                    pass
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                nxt = time.monotonic()


def fly(procs: Procs, inst: int, tag: str, *, realtime: bool, flood_hz: float, signing: bool,
        duration_s: float, timeout_s: float = 300.0, sink: bool = False,
        before_flood: Callable[[], None] | None = None) -> dict[str, Any]:
    """One H.3 flight of ``duration_s`` sim s; returns the autopilot summary, the sim's
    counters and what the flooder sent. ``sink``: the same flood to a port nobody listens on
    (the control run: the flooder's own CPU cost on a shared machine, the autopilot unaffected).
    ``before_flood`` runs once both processes are started and before the flood begins (a ground
    station that connects first)."""
    sim_args = ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1", "--gust", "paper",
                "--duration-s", f"{duration_s + 0.004:g}"]
    if realtime:
        sim_args.append("--realtime")
    summary = procs.workdir / f"summary-{tag}.json"
    ap_args = ["-m", "autopilot", "--instance", str(inst), "--paper", "h3", "--no-zenoh", "--summary", str(summary)]
    if signing:
        key = procs.workdir / "key.txt"
        key.write_text(PASSPHRASE)
        ap_args += ["--signing-key", str(key)]
    # the autopilot first, then the ground station and the flood, then the sim: a lockstep
    # flight lasts about a wall second, and started first it was mostly over before a ground
    # station could connect and the flood begin (CI: 237 datagrams sent in all)
    ap = procs.start(f"autopilot-{tag}", ap_args)
    if before_flood is not None:
        before_flood()
    flooder = Flooder(18570 + inst + (1000 if sink else 0), flood_hz) if flood_hz > 0 else None
    t0 = time.monotonic()
    if flooder is not None:
        flooder.__enter__()
    sim = procs.start(f"sitl-{tag}", sim_args)
    try:
        while sim.poll() is None and time.monotonic() - t0 < timeout_s:
            time.sleep(0.05)
    finally:
        if flooder is not None:
            flooder.__exit__()
    ap.terminate()  # paper mode: the summary is written at exit
    ap.wait(20.0)
    if sim.poll() is None:
        sim.terminate()
        sim.wait(10.0)
    m = SIM_STOP.search(procs.log(f"sitl-{tag}"))
    if m is None or not summary.exists():
        raise RuntimeError(f"{tag}: flight did not finish\n{procs.dump()}")
    out = json.loads(summary.read_text())
    return {"summary": out, "sim_t_s": float(m.group(1)), "periods": int(m.group(2)), "late": int(m.group(3)),
            "hard_landings": int(m.group(4)), "flood_sent": flooder.sent if flooder else 0,
            "flood_addresses": len(flooder.addresses) if flooder else 0,
            "wall_s": time.monotonic() - t0, "autopilot_log": procs.log(f"autopilot-{tag}")}


def _brief(r: dict[str, Any]) -> dict[str, Any]:
    s = r["summary"]
    return {"iae_m_s": s["iae_m_s"], "max_tilt_deg": s["max_tilt_deg"], "controller_faults": s["controller_faults"],
            "late_periods": r["late"], "periods": r["periods"],
            "late_pct": 100.0 * r["late"] / max(1, r["periods"]), "hard_landings": r["hard_landings"],
            "flood_sent": r["flood_sent"], "flood_addresses": r["flood_addresses"],
            "ground_rx_messages": s["ground_link"]["rx_messages"], "ground_peers": s.get("ground_peers"),
            "step_errors": s.get("step_errors"), "wall_s": round(r["wall_s"], 1)}


def micro(addresses: int, broadcasts: int) -> dict[str, float]:
    """In-process cost of the ground link's peer bookkeeping under a flood: ``addresses``
    fresh senders heard (one valid frame each), then ``broadcasts`` fan-out lookups, with
    the table as the flood left it. Runs against whichever ``autopilot`` is on the path (the
    old ``heard(addr)`` signature too), so old and new can be compared in one session."""
    import inspect

    from autopilot.io.links import GroundLink

    link = GroundLink(("127.0.0.1", 0), [("127.0.0.1", 14550), ("127.0.0.1", 14540)], 1, 1)
    new_api = len(inspect.signature(link.heard).parameters) > 1
    try:
        t0 = time.perf_counter()
        for i in range(addresses):
            addr = (f"10.{i >> 16 & 255}.{i >> 8 & 255}.{i & 255}", 40000 + i % 20000)
            link.heard(addr, False) if new_api else link.heard(addr)
        t1 = time.perf_counter()
        n_dest = 0
        for _ in range(broadcasts):
            n_dest = len(link.destinations())
        t2 = time.perf_counter()
    finally:
        link.close()
    return {"addresses": addresses, "heard_us": 1e6 * (t1 - t0) / addresses,
            "destinations_us": 1e6 * (t2 - t1) / broadcasts, "destinations": n_dest}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=100.0, help="fresh source ports per wall second")
    ap.add_argument("--duration-s", type=float, default=30.0, help="sim seconds of H.3 to fly")
    ap.add_argument("--instance", type=int, default=None)
    ap.add_argument("--modes", default="lockstep,realtime")
    ap.add_argument("--signing", default="off,on")
    ap.add_argument("--sink", action="store_true",
                    help="also fly a control run whose flood goes to a closed port")
    ap.add_argument("--micro", type=int, default=0, metavar="N",
                    help="only the in-process bookkeeping cost for N fresh addresses (no flight)")
    args = ap.parse_args()
    if args.micro:
        print(json.dumps(micro(args.micro, 200)))
        return 0
    inst = args.instance if args.instance is not None else free_instances(1)[0]
    results: dict[str, Any] = {"rate_hz": args.rate, "duration_s": args.duration_s}
    for mode in args.modes.split(","):
        for sign in args.signing.split(","):
            runs = {}
            kinds = [("clean", 0.0, False), ("flood", args.rate, False)]
            if args.sink:
                kinds.append(("flood_to_closed_port", args.rate, True))
            for name, flood, sink in kinds:
                with processes() as procs:
                    runs[name] = _brief(fly(procs, inst, f"{mode}-{sign}-{name}", realtime=mode == "realtime",
                                            flood_hz=flood, signing=sign == "on", duration_s=args.duration_s,
                                            sink=sink))
            c, f = runs["clean"], runs["flood"]
            runs["iae_identical"] = c["iae_m_s"] == f["iae_m_s"]
            runs["late_change_pct_of_periods"] = 100.0 * (f["late_periods"] - c["late_periods"]) / max(1, c["periods"])
            results[f"{mode}/signing-{sign}"] = runs
            print(json.dumps({f"{mode}/signing-{sign}": runs}), flush=True)
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
