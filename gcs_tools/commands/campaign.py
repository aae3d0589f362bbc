"""``marscoax campaign run|report|replay``: flight campaigns on Dask (docs/campaigns.md).

- ``run SPEC [--out DIR] [--scheduler ADDR] [--workers N] [--limit N] [--json]``: expand the TOML
  spec, fly what DIR does not hold yet, write Parquet rows as flights finish; ``--json`` prints one
  summary object last.
- ``report DIR [--plots DIR] [--json]``: quantiles, pass rate, failure reasons, worst flights; PNGs.
- ``replay DIR ROW``: re-fly one row as a real two-process lockstep flight (sim + autopilot +
  logger) and print its IAE beside the campaign's; the log is the MCAP a person opens in Foxglove.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

# Axes the two-process stack can fly as flags today (everything else is in-process only).
REPLAYABLE_NOMINAL = {"gust_sigma_scale": 1.0, "feso_scale": 1.0, "controller_scale": 1.0, "mass_scale": 1.0,
                      "inertia_scale": 1.0, "drag_scale": 1.0, "pos_noise_m": 0.0, "vel_noise_mps": 0.0,
                      "att_noise_rad": 0.0}


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    r = sub.add_parser("run", help="fly a campaign spec (TOML) on Dask and write Parquet rows",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    r.add_argument("spec", type=Path, help="campaign spec, e.g. campaigns/h3_stochastic_gusts.toml")
    r.add_argument("--out", type=Path, default=None, help="output folder (default: campaigns-out/<spec name>)")
    r.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="an existing Dask scheduler, e.g. tcp://HOST:8786 (default: an embedded LocalCluster)")
    r.add_argument("--workers", type=int, default=None,
                   help="workers of the embedded cluster (default: one per core)")
    r.add_argument("--limit", type=int, default=None, help="only the spec's first N flights, in its order")
    r.add_argument("--part-every-s", type=float, default=None, metavar="S",
                   help="write finished flights to a part file at least every S wall seconds, so a killed run "
                        "resumes from there (0: after every finished chunk; default 1)")
    r.add_argument("--json", action="store_true", help="print one JSON summary object last, nothing else")
    p = sub.add_parser("report", help="summarise a campaign folder and plot it",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("dir", type=Path, help="the campaign's --out folder")
    p.add_argument("--plots", type=Path, default=None, metavar="DIR", help="write PNG figures here")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    y = sub.add_parser("replay", help="re-fly one row through the real sim + autopilot + logger (lockstep)",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    y.add_argument("dir", type=Path, help="the campaign's --out folder")
    y.add_argument("row", type=int, help="row id to re-fly")
    y.add_argument("--instance", type=int, default=0, help="vehicle instance N (sysid N+1) for the processes")
    y.add_argument("--logs", type=Path, default=Path("logs"), help="where the flight log is written")
    y.add_argument("--timeout", type=float, default=300.0, help="wall seconds before giving up")
    y.add_argument("--json", action="store_true", help="print the comparison as one JSON object")


def run(args: argparse.Namespace) -> int:
    from gcs_tools.research.campaign.spec import SpecError

    try:
        if args.action == "run":
            return _run(args)
        if args.action == "report":
            return _report(args)
        return _replay(args)
    except SpecError as e:
        print(f"marscoax campaign: bad spec: {e}", file=sys.stderr)
        return 2 if e.key == "usage" else 1
    except FileNotFoundError as e:
        print(f"marscoax campaign: {e}", file=sys.stderr)
        return 1


def _run(args: argparse.Namespace) -> int:
    from gcs_tools.research.campaign.runner import run_campaign
    from gcs_tools.research.campaign.spec import SpecError, load_spec

    spec = load_spec(args.spec)
    if args.limit is not None and args.limit < 1:
        raise SpecError("usage", "--limit must be >= 1")
    if args.workers is not None and args.workers < 1:
        raise SpecError("usage", "--workers must be >= 1")
    out = args.out or Path("campaigns-out") / spec.name
    n = min(spec.n_flights(), args.limit or spec.n_flights())
    if not args.json:
        where = args.scheduler or f"embedded LocalCluster ({args.workers or 'one worker per core'})"
        print(f"campaign {spec.name}: {n} of {spec.n_flights()} flights on {where} -> {out}", file=sys.stderr)
    if args.part_every_s is not None and not (math.isfinite(args.part_every_s) and args.part_every_s >= 0):
        print(f"marscoax campaign: error: --part-every-s {args.part_every_s:g}: must be >= 0", file=sys.stderr)
        return 2
    summary = run_campaign(spec, args.spec, out, scheduler=args.scheduler, workers=args.workers,
                           limit=args.limit, progress=not args.json,
                           **({} if args.part_every_s is None else {"part_every_s": args.part_every_s}))
    summary["out"] = str(out)
    if args.json:
        print(json.dumps(summary))
    else:
        q = summary["iae_m_s"]
        print(f"{summary['flights']} flights: {summary['passed']} passed, {summary['failed']} failed; "
              f"IAE p50 {_f(q['p50'])} p90 {_f(q['p90'])} p99 {_f(q['p99'])} max {_f(q['max'])} m*s; "
              f"{summary['flown_now']} flown in {summary['wall_s']:.1f} s")
    return 0


def _f(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def _report(args: argparse.Namespace) -> int:
    from gcs_tools.research.campaign.report import plots, report

    rep = report(args.dir)
    written = plots(args.dir, args.plots) if args.plots else []
    rep["plots"] = [str(p) for p in written]
    if args.json:
        print(json.dumps(rep))
        return 0
    q, t = rep["iae_m_s"], rep["max_tilt_deg"]
    print(f"campaign {rep['name']}: {rep['flights']} of {rep['expected_flights']} flights in the table")
    rate = rep["pass_rate"]
    print(f"  passed          {rep['passed']} ({'n/a' if rate is None else f'{100 * rate:.1f} %'}), "
          f"failed {rep['failed']}")
    for reason, n in rep["failure_reasons"].items():
        print(f"    {n:6d} x {reason}")
    print(f"  IAE [m*s]       p50 {_f(q['p50'])}  p90 {_f(q['p90'])}  p99 {_f(q['p99'])}  max {_f(q['max'])}")
    print(f"  max tilt [deg]  p50 {_f(t['p50'])}  p90 {_f(t['p90'])}  p99 {_f(t['p99'])}  max {_f(t['max'])}")
    print("  worst flights:")
    for w in rep["worst"]:
        extra = ", ".join(f"{a}={w[a]}" for a in rep["axes"])
        print(f"    row {w['row_id']:6d}  IAE {w['iae_m_s']:.3f}  tilt {w['max_tilt_deg']:.1f}  {extra}")
    for p in written:
        print(f"  plot            {p}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from gcs_tools.commands.demo import _wait_logger
    from gcs_tools.commands.stack import Stack, StackError
    from gcs_tools.research.campaign.report import load

    spec, rows = load(args.dir)
    by_id = {int(r["row_id"]): r for r in rows}
    if args.row not in by_id:
        print(f"marscoax campaign replay: row {args.row} is not in {args.dir} "
              f"(rows 0..{spec.n_flights() - 1}, {len(rows)} flown)", file=sys.stderr)
        return 1
    row = spec.row(args.row)
    off = [k for k, nominal in REPLAYABLE_NOMINAL.items() if row.get(k) != nominal]
    if off:
        print(f"marscoax campaign replay: row {args.row} sets {', '.join(off)}, which the two-process "
              "stack cannot fly yet (only seed, preset and gust replay); see docs/campaigns.md", file=sys.stderr)
        return 1
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    inst = args.instance
    run_dir = args.logs / f"replay-{stamp}-i{inst}"
    summary_path = run_dir / "autopilot-summary.json"
    t0 = time.monotonic()
    try:
        with Stack(inst, run_dir) as stack:
            ap_args = ["--instance", str(inst), "--preset", row["preset"], "--paper", row["experiment"],
                       "--exit-when-done", "--summary", str(summary_path)]
            if row.get("duration_s") is not None:
                ap_args += ["--paper-duration-s", repr(float(row["duration_s"]))]
            ap = stack.start("autopilot", "autopilot", ap_args)
            stack.wait_for_line(ap, "ground link on", 20.0)
            lg = stack.start("logger", "gcs_tools.flightlog.logger", ["--instance", str(inst), "--out", str(args.logs)])
            log_path = stack.wait_for_line(lg, "->", 20.0).split("->", 1)[1].strip()
            _wait_logger(inst, 20.0)
            stack.start("sitl", "sitl", ["--instance", str(inst), "--gust", row["gust"], "--seed", str(row["seed"]),
                                         "--initial-pos", "3,0,1"])
            deadline = time.monotonic() + args.timeout
            while ap.proc.poll() is None:
                if time.monotonic() > deadline:
                    raise StackError(f"replay did not finish within {args.timeout:g} s")
                stack.check_alive(allow_exited=("autopilot",))
                time.sleep(0.2)
            stack.stop()
    except StackError as e:
        print(f"marscoax campaign replay: {e}", file=sys.stderr)
        return 1
    ap_summary: dict[str, Any] = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    flown = ap_summary.get("iae_m_s")
    campaign_iae = by_id[args.row]["iae_m_s"]
    same = flown is not None and campaign_iae is not None and flown == campaign_iae
    out = {"row_id": args.row, "campaign_iae_m_s": campaign_iae, "replay_iae_m_s": flown,
           "bit_identical": same, "log": log_path, "process_logs": str(run_dir), "wall_s": time.monotonic() - t0}
    if args.json:
        print(json.dumps(out))
    else:
        diff = "n/a" if flown is None or campaign_iae is None else f"{flown - campaign_iae:+.3e}"
        print(f"row {args.row}: campaign IAE {_f(campaign_iae)} m*s, two-process replay {_f(flown)} m*s "
              f"({'bit-identical' if same else 'DIFFERENT by ' + diff})")
        print(f"  flight log      {log_path}")
    return 0 if same else 1
