"""`marscoax reproduce [h2|h3|h4|h5|pid|all] [--json] [--plots DIR] [--preset ...]`.

Runs the paper's experiments in process (gcs_tools.research.paper_experiments) and prints our
numbers beside the paper's. ``--json`` prints one object keyed by experiment
('h2', 'h3', 'h4', 'h5', 'pid'). ``--plots DIR`` writes PNGs equivalent to Figs. H1-H9:

    H1  figH1_eso_comparison.png    H2/H6  h3_figH2_path_3d.png / h5_figH6_path_3d.png
    H3  h3_figH3_tracking.png, h3_figH3_tracking_vs_pid.png    H7  h5_figH7_tracking.png
    H4  h3_figH4_attitude.png / H8 h5_figH8_attitude.png       H5  h3_figH5_inputs.png / H9 h5_figH9_inputs.png
    (plus h3_/h5_disturbance.png: lumped disturbance truth vs FESO estimate, and h3_/h5_tilt.png:
    the tilt acos(cos phi cos theta) with the MAX_TILT_DEG line; no paper figure)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

NAMES = ("h2", "h3", "h4", "h5", "pid")
PRESETS = ("paper", "paper_h1", "tuned")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("experiment", nargs="?", default="all", choices=(*NAMES, "all"),
                        help="which experiment of Appendix H (default: all)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plots", metavar="DIR", default=None, help="write PNG figures to DIR")
    parser.add_argument("--preset", choices=PRESETS, default="paper",
                        help="controller preset (autopilot.control.controller.ControllerConfig.preset)")
    parser.add_argument("--h2-input", choices=("zero", "sine", "pd"), default="zero",
                        help="known input u of the H.2 plant (the paper does not say)")
    parser.add_argument("--no-variants", action="store_true",
                        help="skip the H.3 reconstruction-choice variants (about 10 s)")


def _run_one(name: str, args: argparse.Namespace) -> dict[str, Any]:
    from gcs_tools.research import paper_experiments as pe

    if name == "h2":
        return pe.h2(u_input=args.h2_input)
    if name == "h3":
        res = pe.h3(args.preset)
        if not args.no_variants:
            res["variants_iae_m_s"] = pe.h3_variants(args.preset)
        return res
    if name == "h4":
        return pe.h4(args.preset)
    if name == "h5":
        return pe.h5(args.preset)
    return pe.pid(args.preset)


def _plots(results: dict[str, dict[str, Any]], out_dir: str) -> list[str]:
    from autopilot.control.controller import ControllerConfig
    from gcs_tools.flightlog import plots

    written: list[str] = []
    if "h2" in results:
        r = results["h2"]
        written.append(str(plots.plot_eso_comparison(out_dir, r["_t_s"], r["_d_true"],
                                                     r["_estimates"], name="figH1_eso_comparison.png")))
    for key in ("h3", "h5"):
        if key in results and "_result" in results[key]:
            c = results[key]["_result"]
            paths = plots.plot_flight(out_dir, c.t_s, c.pos_enu_m, c.ref_enu_m, c.euler_rad, c.u,
                                      dist_true=c.lumped_w_true_enu_mps2,
                                      dist_est=c.lumped_w_hat_enu_mps2, prefix=f"{key}_",
                                      paper_figs=(2, 3, 4, 5) if key == "h3" else (6, 7, 8, 9),
                                      max_tilt_deg=ControllerConfig().max_tilt_deg)
            written.extend(str(p) for p in paths)
    if "pid" in results:
        for key in ("h3", "h5"):
            r = results["pid"][key]
            p = plots.plot_tracking_comparison(
                out_dir, r["_proposed"]["_t_s"], r["_proposed"]["_ref_enu_m"],
                {"proposed (FESO + backstepping)": r["_proposed"]["_pos_enu_m"],
                 "high-order PID": r["_pid"]["_pos_enu_m"]},
                name=f"{key}_figH3_tracking_vs_pid.png" if key == "h3" else f"{key}_tracking_vs_pid.png")
            written.append(str(p))
    return written


def _f(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4f}"
    return str(v)


def _table(results: dict[str, dict[str, Any]]) -> list[str]:
    rows: list[tuple[str, Any, Any]] = []
    if "h2" in results:
        r = results["h2"]
        rows.append((f"H.2 (u = {r['u_input']}): disturbance estimation error after 1 s", None, None))
        for name, o in r["observers"].items():
            rows.append((f"  {name}: RMS / max", f"{_f(o['rms_err_after_1s'])} / "
                         f"{_f(o['max_abs_err_after_1s'])}", None))
        rows.append(("  FESO beats linear ESO", r["feso_beats_leso"], "yes (Fig. H1)"))
    if "h3" in results:
        r = results["h3"]
        rows.append((f"H.3 flight (preset {r['preset']})", None, None))
        rows.append(("  IAE total [m s]", r["iae_m_s"], r["paper_iae_m_s"]))
        for ax in "xyz":
            rows.append((f"  IAE {ax} [m s]", r[f"iae_{ax}_m_s"], None))
        rows.append(("  max tilt acos(cos phi cos theta) [deg]", r["max_tilt_deg"], None))
        rows.append(("  max |phi|, |theta| [deg]", f"{_f(r['max_abs_phi_deg'])}, "
                     f"{_f(r['max_abs_theta_deg'])}", "bounded (Fig. H4)"))
        rows.append(("  u1 range [m/s^2]", f"{_f(r['u1_min_mps2'])} .. {_f(r['u1_max_mps2'])}", None))
        for k, v in r.get("variants_iae_m_s", {}).items():
            if k not in ("preset", "paper_iae_m_s"):
                rows.append((f"  variant {k}: IAE", v, None))
    if "h4" in results:
        r = results["h4"]
        rows.append(("H.4 Table H5 (FESO params x factor): IAE [m s]", None, None))
        for row in r["table_h5_feso"]:
            rows.append((f"  x{row['factor']}", row["iae_m_s"], row["paper_iae_m_s"]))
        rows.append(("H.4 Table H6 (controller params x factor): IAE [m s]", None, None))
        for row in r["table_h6_controller"]:
            rows.append((f"  x{row['factor']}", row["iae_m_s"], row["paper_iae_m_s"]))
    if "h5" in results:
        r = results["h5"]
        rows.append(("H.5 circle", None, None))
        rows.append(("  IAE total [m s]", r["iae_m_s"], "(not printed)"))
        rows.append(("  max tilt acos(cos phi cos theta) [deg]", r["max_tilt_deg"], None))
        rows.append(("  max |phi|, |theta| [deg]", f"{_f(r['max_abs_phi_deg'])}, "
                     f"{_f(r['max_abs_theta_deg'])}", "bounded (Fig. H8)"))
        rows.append(("  u1 range [m/s^2]", f"{_f(r['u1_min_mps2'])} .. {_f(r['u1_max_mps2'])}", None))
    if "pid" in results:
        r = results["pid"]
        rows.append(("Proposed vs high-order PID (same loop): IAE [m s]", None, None))
        for key in ("h3", "h5"):
            rows.append((f"  {key}: proposed / PID", f"{_f(r[key]['proposed']['iae_m_s'])} / "
                         f"{_f(r[key]['pid']['iae_m_s'])}",
                         "proposed better (Fig. H3)" if key == "h3" else None))
    width = max(len(r[0]) for r in rows) if rows else 10
    lines = [f"{'quantity':<{width}}  {'ours':>22}  paper", "-" * (width + 40)]
    for label, ours, paper in rows:
        if ours is None and paper is None:
            lines.append(label)
        else:
            lines.append(f"{label:<{width}}  {_f(ours):>22}  {_f(paper)}")
    return lines


def run(args: argparse.Namespace) -> int:
    from gcs_tools.research.paper_experiments import public

    names = NAMES if args.experiment == "all" else (args.experiment,)
    results: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()
    for name in names:
        if not args.json:
            print(f"running {name} ...", file=sys.stderr, flush=True)
        results[name] = _run_one(name, args)
    written = _plots(results, args.plots) if args.plots else []
    if args.json:
        out = {name: public(r) for name, r in results.items()}
        print(json.dumps(out, indent=1, allow_nan=True))
    else:
        print("\n".join(_table(results)))
        for p in written:
            print(f"wrote {p}")
        print(f"({time.perf_counter() - t0:.1f} s)")
    return 0
