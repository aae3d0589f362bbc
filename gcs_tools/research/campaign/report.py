"""``marscoax campaign report``: a campaign table summarised, and the figures a person looks at.

Figures (matplotlib Agg, no pyplot): IAE histogram and CDF, IAE and max tilt against every swept
axis, a heatmap of the median IAE for a two-axis grid, and the 3-D paths of the worst five
flights over their reference (re-flown in process from their rows: a flight is a pure function
of its row, so the path is the one the campaign scored).
"""

from __future__ import annotations

import collections
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from gcs_tools.research.campaign.flight import cosim_for
from gcs_tools.research.campaign.runner import read_rows, summarize
from gcs_tools.research.campaign.spec import CampaignSpec, axis_names, parse_spec
from gcs_tools.research.cosim import run_cosim

WORST_N = 5


def load(out_dir: Path) -> tuple[CampaignSpec, list[dict[str, Any]]]:
    spec_path = out_dir / "spec.toml"
    if not spec_path.exists():
        raise FileNotFoundError(f"{out_dir} holds no campaign (no spec.toml): run `marscoax campaign run` first")
    spec = parse_spec(tomllib.loads(spec_path.read_text()), default_name=out_dir.name)
    return spec, read_rows(out_dir)


def report(out_dir: Path) -> dict[str, Any]:
    spec, rows = load(out_dir)
    out = summarize(rows)
    out["name"] = spec.name
    out["expected_flights"] = spec.n_flights()
    out["pass_rate"] = out["passed"] / out["flights"] if out["flights"] else None
    out["failure_reasons"] = dict(collections.Counter(
        (r["reason"] or "").split(" ")[0] if not r["reason"].startswith("max tilt") else "max tilt"
        for r in rows if not r["passed"]).most_common())
    finite = [r for r in rows if r["iae_m_s"] is not None and math.isfinite(r["iae_m_s"])]
    worst = sorted(finite, key=lambda r: -r["iae_m_s"])[:WORST_N]
    axes = axis_names(spec)
    out["worst"] = [{"row_id": r["row_id"], "iae_m_s": r["iae_m_s"], "max_tilt_deg": r["max_tilt_deg"],
                     "passed": r["passed"], "reason": r["reason"], **{a: r[a] for a in axes}} for r in worst]
    out["axes"] = axes
    return out


def _fig(w: float = 6.4, h: float = 4.0) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=100)


def plots(out_dir: Path, plot_dir: Path) -> list[Path]:
    """Write the PNGs; return their paths."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    spec, rows = load(out_dir)
    plot_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        FigureCanvasAgg(fig)
        fig.tight_layout()
        path = plot_dir / name
        fig.savefig(path)
        written.append(path)

    iae = np.asarray([r["iae_m_s"] for r in rows if r["iae_m_s"] is not None], dtype=float)
    iae = iae[np.isfinite(iae)]
    if len(iae):
        fig = _fig(9.6, 4.0)
        ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
        ax1.hist(iae, bins=min(50, max(5, len(iae) // 10)), color="tab:blue")
        ax1.set_xlabel("IAE [m·s]")
        ax1.set_ylabel("flights")
        ax1.set_title(f"{spec.name}: IAE histogram ({len(iae)} flights)")
        xs = np.sort(iae)
        ax2.plot(xs, np.arange(1, len(xs) + 1) / len(xs), color="tab:blue")
        ax2.set_xlabel("IAE [m·s]")
        ax2.set_ylabel("fraction of flights ≤ IAE")
        ax2.set_title("IAE CDF")
        ax2.grid(True, alpha=0.3)
        save(fig, "iae_hist_cdf.png")
    axes = axis_names(spec)
    for a in axes:
        vals = [r[a] for r in rows]
        if isinstance(vals[0], str):
            cats = sorted(set(vals))
            x = np.asarray([cats.index(v) for v in vals], dtype=float)
        else:
            cats = None
            x = np.asarray(vals, dtype=float)
        fig = _fig(9.6, 4.0)
        for i, (key, label) in enumerate((("iae_m_s", "IAE [m·s]"), ("max_tilt_deg", "max tilt [deg]"))):
            ax = fig.add_subplot(1, 2, i + 1)
            y = np.asarray([r[key] if r[key] is not None else np.nan for r in rows], dtype=float)
            ok = np.asarray([bool(r["passed"]) for r in rows])
            ax.scatter(x[ok], y[ok], s=8, color="tab:blue", label="passed")
            ax.scatter(x[~ok], y[~ok], s=8, color="tab:red", label="failed")
            ax.set_xlabel(a)
            ax.set_ylabel(label)
            if cats is not None:
                ax.set_xticks(range(len(cats)), cats)
            ax.grid(True, alpha=0.3)
            if i == 0:
                ax.legend(fontsize=8)
        save(fig, f"vs_{a}.png")
    grid = [g.name for g in spec.grid_axes if g.name != "seed"]
    if len(grid) == 2:
        ga, gb = (next(g for g in spec.grid_axes if g.name == n) for n in grid)
        va, vb = list(ga.values or ()), list(gb.values or ())
        med = np.full((len(va), len(vb)), np.nan)
        for i, a_v in enumerate(va):
            for j, b_v in enumerate(vb):
                cell = [r["iae_m_s"] for r in rows if r[ga.name] == a_v and r[gb.name] == b_v
                        and r["iae_m_s"] is not None]
                if cell:
                    med[i, j] = float(np.median(cell))
        fig = _fig(6.4, 5.0)
        ax = fig.add_subplot(1, 1, 1)
        im = ax.imshow(med, origin="lower", cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(vb)), [f"{v:g}" if isinstance(v, float) else str(v) for v in vb])
        ax.set_yticks(range(len(va)), [f"{v:g}" if isinstance(v, float) else str(v) for v in va])
        ax.set_xlabel(gb.name)
        ax.set_ylabel(ga.name)
        for i in range(len(va)):
            for j in range(len(vb)):
                if np.isfinite(med[i, j]):
                    ax.text(j, i, f"{med[i, j]:.1f}", ha="center", va="center", color="w", fontsize=8)
        fig.colorbar(im, ax=ax, label="median IAE [m·s]")
        ax.set_title(f"{spec.name}: median IAE per cell")
        save(fig, f"heatmap_{ga.name}_{gb.name}.png")
    worst = report(out_dir)["worst"]
    if worst:
        by_id = {r["row_id"]: r for r in rows}
        fig = _fig(7.0, 6.0)
        ax = fig.add_subplot(1, 1, 1, projection="3d")
        ref_drawn = False
        for w in worst:
            res = _refly(spec, by_id[w["row_id"]])
            if not ref_drawn:
                ax.plot(*res.ref_enu_m.T, "k--", lw=1.0, label="reference")
                ref_drawn = True
            ax.plot(*res.pos_enu_m.T, lw=1.0, label=f"row {w['row_id']}: IAE {w['iae_m_s']:.1f}")
        ax.set_xlabel("x east [m]")
        ax.set_ylabel("y north [m]")
        ax.set_zlabel("z up [m]")
        ax.legend(fontsize=7)
        ax.set_title(f"{spec.name}: the {len(worst)} worst flights")
        save(fig, "worst_paths_3d.png")
    return written


def _refly(spec: CampaignSpec, row: dict[str, Any]) -> Any:
    return run_cosim(*cosim_for(spec.row(int(row["row_id"]))))
