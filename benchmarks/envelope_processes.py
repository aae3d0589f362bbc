"""Benchmark: does the flight envelope hold through the real processes (issue 15, docs/envelope.md)?

Flies every mission in ``missions/`` and the paper's H.3 and H.5 with preset ``mission`` (the
envelope on at MAX_TILT_DEG 65°) as ``marscoax demo`` flights: sim + autopilot + logger, the
paper's gust. Each flight is flown in lockstep and in real time ×4 (``--realtime --speed 4``),
and optionally (``--busy``) in real time ×4 again while a busy-loop process keeps one core
occupied. Prints one Markdown row per flight: max tilt against the limit + 1°, landed,
touchdown error, IAE, real-time factor and the load average at the start. Asserts nothing.

    python benchmarks/envelope_processes.py [--busy] [--modes lockstep,rt4]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = sorted(p.stem for p in (ROOT / "missions").glob("*.plan"))
LIMIT_DEG = 65.0  # MISSION_MAX_TILT_DEG, the default of preset 'mission' (docs/envelope.md §4)


def demo(flight: str, mode: str, logs: Path, instance: int) -> dict:
    args = [sys.executable, "-m", "gcs_tools.cli", "demo", "--json", "--no-progress", "--instance", str(instance),
            "--logs", str(logs), "--preset", "mission"]
    args += ["--paper", flight] if flight in ("h3", "h5") else ["--mission", flight]
    if mode != "lockstep":
        args += ["--realtime", "--speed", "4"]
    out = subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=900)
    try:
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        return {"error": (out.stderr or out.stdout)[-300:]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--busy", action="store_true", help="also fly real time x4 with a busy loop on one core")
    ap.add_argument("--modes", default="lockstep,rt4")
    ap.add_argument("--flights", default=",".join(["h3", "h5", *MISSIONS]))
    args = ap.parse_args()
    modes = args.modes.split(",") + (["rt4_busy"] if args.busy else [])
    print(f"| flight | mode | max tilt [deg] | <= {LIMIT_DEG + 1:.0f} | landed | touchdown [m] | IAE [m s] | rtf | "
          "load avg |")
    print("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for flight in args.flights.split(","):
            for mode in modes:
                load = os.getloadavg()[0]
                busy = None
                if mode == "rt4_busy":
                    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
                try:
                    s = demo(flight, mode, Path(tmp), instance=47)
                finally:
                    if busy is not None:
                        busy.kill()
                        busy.wait()
                if "error" in s:
                    print(f"| {flight} | {mode} | failed: {s['error']!r} |||||||")
                    continue
                tilt = s.get("max_tilt_deg")
                td = s.get("touchdown_error_m")
                td_text = "-" if td is None else f"{td:.3f}"
                print(f"| {flight} | {mode} | {tilt:.2f} | {'yes' if tilt <= LIMIT_DEG + 1 else 'NO'} | "
                      f"{s.get('landed')} | {td_text} | {s.get('iae_m_s', float('nan')):.3f} | "
                      f"{s.get('rtf', float('nan')):.2f} | {load:.1f} |", flush=True)


if __name__ == "__main__":
    main()
