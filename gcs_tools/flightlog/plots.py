"""PNG figures in the style of the paper's Figs. H1-H9 (matplotlib, Agg, no pyplot).

Used by ``marscoax reproduce --plots DIR`` and by the log tools (arrays read back from an
MCAP log), so the signatures take plain arrays:

* :func:`plot_flight` - 3-D path vs reference (H2/H6), per-axis tracking (H3/H7),
  attitude angles (H4/H8), control inputs (H5/H9), disturbance estimates if given.
* :func:`plot_eso_comparison` - disturbance estimates of several observers (H1).
* :func:`plot_tracking_comparison` - one reference, several controllers (H3's
  "proposed vs high-order PID").

matplotlib is imported inside the functions (keeps CLI start-up fast) and only through
its object-oriented API (``Figure`` + ``FigureCanvasAgg``): no global pyplot state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

AXES = ("x", "y", "z")


def _figure(rows: int = 1, cols: int = 1, size: tuple[float, float] = (8.0, 6.0)) -> tuple[Any, Any]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(rows, cols, squeeze=False)
    return fig, axs


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _arr(a: Any, cols: int | None = None) -> np.ndarray:
    out = np.asarray(a, dtype=float)
    if cols is not None and (out.ndim != 2 or out.shape[1] < cols):
        raise ValueError(f"expected an (N, {cols}) array, got shape {out.shape}")
    return out


def _smooth(x: np.ndarray, t: np.ndarray, window_s: float = 0.2) -> np.ndarray:
    """Centred moving average over ``window_s`` (the readable line over a noisy input's band)."""
    if len(t) < 3:
        return x
    dt = float(np.median(np.diff(t)))
    n = max(1, int(round(window_s / dt))) if dt > 0 else 1
    if n <= 1 or n >= len(x):
        return x
    kernel = np.ones(n) / n
    pad = np.pad(x, (n // 2, n - 1 - n // 2), mode="edge")
    return np.convolve(pad, kernel, mode="valid")


def _mark_events(ax: Any, events: Sequence[tuple[float, str]]) -> None:
    """Vertical lines with short labels at mode changes and reached mission items."""
    y1 = ax.get_ylim()[1]
    for t_ev, label in events:
        ax.axvline(t_ev, color="0.5", lw=0.6, ls=":")
        ax.text(t_ev, y1, label, rotation=90, fontsize=6, va="top", ha="right", color="0.3")


def plot_flight(out_dir: str | Path, t_s: Sequence[float] | np.ndarray, pos_enu_m: Any, ref_enu_m: Any,
                euler_rad: Any, u: Any, dist_true: Any = None, dist_est: Any = None,
                dist_labels: Sequence[str] | None = None, prefix: str = "",
                paper_figs: Sequence[int] | None = None, max_tilt_deg: float | None = None,
                events: Sequence[tuple[float, str]] = ()) -> list[Path]:
    """Write the flight figures; returns the PNG paths in the order written.

    Parameters
    ----------
    out_dir : directory (created if missing).
    t_s : (N,) time in s.
    pos_enu_m, ref_enu_m : (N, 3) position and reference, ENU m.
    euler_rad : (N, 3) phi, theta, psi in rad (plotted in degrees).
    u : (N, 4) u1 (m/s^2), u2..u4 (rad/s^2).
    dist_true, dist_est : optional (N, k) disturbance truth / estimate (same columns,
        e.g. the lumped w_x, w_y, w_z in m/s^2); a figure is added if either is given.
    dist_labels : y-axis label per disturbance column (default ``w_x [m/s^2]``, ...).
    prefix : file-name prefix, e.g. ``"h3_"``.
    paper_figs : the paper's figure numbers of the path, tracking, attitude and inputs figures
        (H.3: 2, 3, 4, 5; H.5: 6, 7, 8, 9); the file names then say so (``h3_figH2_path_3d.png``).
    max_tilt_deg : the MAX_TILT_DEG limit drawn on the tilt figure (none drawn if None).
    events : (t_s, label) markers (mode changes, reached items) on the tracking and tilt figures.

    The tilt figure (last) plots marscoax_base.frames.tilt_rad, the one tilt of the project.
    """
    out = Path(out_dir)
    t = _arr(t_s)
    pos = _arr(pos_enu_m, 3)
    ref = _arr(ref_enu_m, 3)
    eul = _arr(euler_rad, 3)
    uu = _arr(u, 4)
    paths: list[Path] = []
    figs = list(paper_figs) if paper_figs is not None else [None] * 4

    def fname(i: int, base: str) -> str:
        return f"{prefix}figH{figs[i]}_{base}.png" if figs[i] is not None else f"{prefix}{base}.png"

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 6.0), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax3 = fig.add_subplot(projection="3d")
    ax3.plot(ref[:, 0], ref[:, 1], ref[:, 2], "r--", lw=1.2, label="reference")
    ax3.plot(pos[:, 0], pos[:, 1], pos[:, 2], "b-", lw=1.0, label="UAV")
    ax3.scatter([pos[0, 0]], [pos[0, 1]], [pos[0, 2]], c="k", marker="o", s=15, label="start")
    ax3.set_xlabel("x east [m]")
    ax3.set_ylabel("y north [m]")
    ax3.set_zlabel("z up [m]")
    ax3.legend(loc="upper left")
    ax3.set_title("Trajectory tracking in 3-D")
    paths.append(_save(fig, out / fname(0, "path_3d")))

    fig, axs = _figure(3, 2, (11.0, 8.0))
    for i, name in enumerate(AXES):
        a = axs[i][0]
        a.plot(t, ref[:, i], "r--", lw=1.2, label=f"{name}_r")
        a.plot(t, pos[:, i], "b-", lw=1.0, label=name)
        a.set_ylabel(f"{name} [m]")
        a.legend(loc="best", fontsize=8)
        a.grid(alpha=0.3)
        b = axs[i][1]
        b.plot(t, ref[:, i] - pos[:, i], "k-", lw=1.0)
        b.set_ylabel(f"e_{name} [m]")
        b.grid(alpha=0.3)
    axs[2][0].set_xlabel("t [s]")
    axs[2][1].set_xlabel("t [s]")
    if events:
        _mark_events(axs[0][0], events)
    fig.suptitle("Tracking per axis (left) and tracking error (right)")
    paths.append(_save(fig, out / fname(1, "tracking")))

    fig, axs = _figure(3, 1, (8.0, 7.0))
    for i, name in enumerate(("phi", "theta", "psi")):
        axs[i][0].plot(t, np.degrees(eul[:, i]), "b-", lw=1.0)
        axs[i][0].set_ylabel(f"{name} [deg]")
        axs[i][0].grid(alpha=0.3)
    axs[2][0].set_xlabel("t [s]")
    fig.suptitle("Attitude angles")
    paths.append(_save(fig, out / fname(2, "attitude")))

    fig, axs = _figure(4, 1, (8.0, 8.0))
    labels = ("u1 [m/s^2]", "u2 [rad/s^2]", "u3 [rad/s^2]", "u4 [rad/s^2]")
    for i in range(4):
        # the raw input as a light band, a 0.2 s moving average on top (u4 chatters at the step rate)
        axs[i][0].plot(t, uu[:, i], "-", color="tab:blue", lw=0.5, alpha=0.3, label="raw")
        axs[i][0].plot(t, _smooth(uu[:, i], t), "b-", lw=1.1, label="0.2 s mean")
        axs[i][0].set_ylabel(labels[i])
        axs[i][0].grid(alpha=0.3)
    axs[3][0].legend(loc="best", fontsize=7)
    axs[3][0].set_xlabel("t [s]")
    fig.suptitle("Control inputs")
    paths.append(_save(fig, out / fname(3, "inputs")))

    if dist_true is not None or dist_est is not None:
        ref_arr = _arr(dist_true if dist_true is not None else dist_est)
        ref_arr = ref_arr.reshape(len(t), -1)
        k = ref_arr.shape[1]
        fig, axs = _figure(k, 1, (8.0, 2.3 * k + 1.0))
        for i in range(k):
            a = axs[i][0]
            if dist_true is not None:
                a.plot(t, _arr(dist_true).reshape(len(t), -1)[:, i], "r--", lw=1.2, label="true")
            if dist_est is not None:
                a.plot(t, _arr(dist_est).reshape(len(t), -1)[:, i], "b-", lw=0.8, label="estimate")
            a.set_ylabel(dist_labels[i] if dist_labels else f"w_{AXES[i] if i < 3 else i} [m/s^2]")
            a.legend(loc="best", fontsize=8)
            a.grid(alpha=0.3)
        axs[k - 1][0].set_xlabel("t [s]")
        fig.suptitle("Lumped disturbance and its estimate")
        paths.append(_save(fig, out / f"{prefix}disturbance.png"))

    from marscoax_base.frames import tilt_rad

    fig, axs = _figure(1, 1, (9.0, 4.0))
    a = axs[0][0]
    tilt = np.degrees([tilt_rad(p, q) for p, q in eul[:, 0:2]])
    a.plot(t, np.degrees(np.abs(eul[:, 0])), "-", color="tab:green", lw=0.6, alpha=0.6, label="|phi|")
    a.plot(t, np.degrees(np.abs(eul[:, 1])), "-", color="tab:orange", lw=0.6, alpha=0.6, label="|theta|")
    a.plot(t, tilt, "b-", lw=1.1, label="tilt acos(cos phi cos theta)")
    if max_tilt_deg is not None:
        a.axhline(max_tilt_deg, color="r", ls="--", lw=1.0, label=f"MAX_TILT_DEG {max_tilt_deg:g}")
    a.set_ylabel("[deg]")
    a.set_xlabel("t [s]")
    a.grid(alpha=0.3)
    a.legend(loc="upper right", fontsize=7)
    if events:
        _mark_events(a, events)
    fig.suptitle("Tilt of the body z axis from vertical")
    paths.append(_save(fig, out / f"{prefix}tilt.png"))
    return paths


def plot_eso_comparison(out_dir: str | Path, t_s: Any, d_true: Any,
                        estimates: Mapping[str, Any], name: str = "h1_eso_comparison.png") -> Path:
    """Fig. H1: the true disturbance and each observer's estimate (top), errors (bottom)."""
    t = _arr(t_s)
    d = _arr(d_true)
    fig, axs = _figure(2, 1, (8.0, 6.5))
    axs[0][0].plot(t, d, "k--", lw=1.5, label="d(t)")
    for label, est in estimates.items():
        e = _arr(est)
        axs[0][0].plot(t, e, lw=1.0, label=label)
        axs[1][0].plot(t, d - e, lw=1.0, label=label)
    axs[0][0].set_ylabel("disturbance")
    axs[0][0].legend(loc="best", fontsize=8)
    axs[1][0].set_ylabel("estimation error")
    axs[1][0].set_xlabel("t [s]")
    axs[1][0].legend(loc="best", fontsize=8)
    # the interesting part of the error is after the initial peak: zoom to the tail's range
    tail = t > t[0] + 0.2 * (t[-1] - t[0])
    if tail.any():
        errs = [np.abs(d[tail] - _arr(e)[tail]).max() for e in estimates.values()]
        if errs and max(errs) > 0.0:
            lim = 1.5 * max(errs)
            axs[1][0].set_ylim(-lim, lim)
    for a in axs[:, 0]:
        a.grid(alpha=0.3)
    fig.suptitle("Disturbance estimation: FESO vs baselines")
    return _save(fig, Path(out_dir) / name)


def plot_tracking_comparison(out_dir: str | Path, t_s: Any, ref_enu_m: Any,
                             runs: Mapping[str, Any], name: str = "tracking_comparison.png") -> Path:
    """Per-axis tracking of several controllers against one reference (Fig. H3 style)."""
    t = _arr(t_s)
    ref = _arr(ref_enu_m, 3)
    fig, axs = _figure(3, 2, (11.0, 8.0))
    for i, ax_name in enumerate(AXES):
        axs[i][0].plot(t, ref[:, i], "k--", lw=1.2, label="reference")
        for label, pos in runs.items():
            p = _arr(pos, 3)
            axs[i][0].plot(t, p[:, i], lw=1.0, label=label)
            axs[i][1].plot(t, ref[:, i] - p[:, i], lw=1.0, label=label)
        axs[i][0].set_ylabel(f"{ax_name} [m]")
        axs[i][1].set_ylabel(f"e_{ax_name} [m]")
        for a in axs[i]:
            a.grid(alpha=0.3)
            a.legend(loc="best", fontsize=8)
    axs[2][0].set_xlabel("t [s]")
    axs[2][1].set_xlabel("t [s]")
    fig.suptitle("Tracking: proposed controller vs baseline")
    return _save(fig, Path(out_dir) / name)
