"""gcs_tools.flightlog.plots writes real, non-empty PNGs for the flight and observer figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs_tools.flightlog.plots import plot_eso_comparison, plot_flight, plot_tracking_comparison

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _data(n: int = 200):
    t = np.linspace(0.0, 10.0, n)
    ref = np.column_stack((3 * np.cos(0.4 * t), 3 * np.sin(0.4 * t), 1.0 + 0 * t))
    pos = ref + 0.05 * np.sin(t)[:, None]
    eul = 0.1 * np.column_stack((np.sin(t), np.cos(t), 0 * t))
    u = np.column_stack((3.71 + 0 * t, np.sin(t), np.cos(t), 0 * t))
    return t, pos, ref, eul, u


def _is_png(p: Path) -> bool:
    return p.is_file() and p.stat().st_size > 5000 and p.read_bytes()[:8] == PNG_MAGIC


def test_plot_flight_writes_all_figures(tmp_path: Path) -> None:
    t, pos, ref, eul, u = _data()
    w = np.column_stack((2 * np.sin(0.6 * t), 2 * np.sin(0.5 * t), 2 * np.sin(0.4 * t)))
    paths = plot_flight(tmp_path / "out", t, pos, ref, eul, u, dist_true=w, dist_est=0.9 * w,
                        prefix="h3_")
    assert [p.name for p in paths] == ["h3_path_3d.png", "h3_tracking.png", "h3_attitude.png",
                                       "h3_inputs.png", "h3_disturbance.png", "h3_tilt.png"]
    assert all(_is_png(p) for p in paths)


def test_plot_flight_without_disturbance_and_from_lists(tmp_path: Path) -> None:
    t, pos, ref, eul, u = _data(50)
    paths = plot_flight(tmp_path, t.tolist(), pos.tolist(), ref.tolist(), eul.tolist(), u.tolist())
    assert len(paths) == 5 and all(_is_png(p) for p in paths)


def test_plot_flight_rejects_wrong_shapes(tmp_path: Path) -> None:
    t, pos, ref, eul, u = _data(20)
    with pytest.raises(ValueError):
        plot_flight(tmp_path, t, pos[:, :2], ref, eul, u)


def test_eso_and_tracking_comparisons(tmp_path: Path) -> None:
    t, pos, ref, _, _ = _data()
    d = np.sin(t)
    p = plot_eso_comparison(tmp_path, t, d, {"FESO": 0.95 * d, "LESO": 1.05 * d})
    assert _is_png(p)
    q = plot_tracking_comparison(tmp_path, t, ref, {"a": pos, "b": ref}, name="cmp.png")
    assert q.name == "cmp.png" and _is_png(q)
