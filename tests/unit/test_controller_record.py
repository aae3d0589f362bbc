"""One controller-record layout from the autopilot's publisher to the log tools (issue 11).

The autopilot's own sample builder (``autopilot.app.controller_sample``) feeds the MCAP writer
with the declared ``CONTROLLER_FIELDS``; the log tools read the disturbance estimate back by
the same names. On the old code the log tools looked for ``dhat_*_mps2`` (a second, 20-field
layout) and ``plot_arrays`` did not exist: the estimate of a real flight was never plotted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from autopilot.app import controller_sample
from autopilot.control.controller import FlatnessController
from autopilot.guidance.reference import H3Reference
from autopilot.records import VehicleState
from gcs_tools.flightlog.flight_log import FlightLogWriter
from gcs_tools.flightlog.log_tools import controller_series, iae_from_series, plot_arrays
from gcs_tools.flightlog.plots import plot_flight
from marscoax_base.controller_record import (
    CONTROLLER_FIELDS,
    DISTURBANCE_ESTIMATE_FIELDS,
    INPUT_FIELDS,
    STATE_REF_FIELDS,
    TOPIC,
    ControllerRecord,
)


def test_layout_is_state_reference_then_the_controller_internals() -> None:
    assert CONTROLLER_FIELDS == STATE_REF_FIELDS + ControllerRecord.FIELDS
    assert len(set(CONTROLLER_FIELDS)) == len(CONTROLLER_FIELDS)
    assert set(DISTURBANCE_ESTIMATE_FIELDS) | set(INPUT_FIELDS) <= set(ControllerRecord.FIELDS)


def test_the_autopilots_records_plot_their_disturbance_estimate(tmp_path: Path) -> None:
    ref = H3Reference()
    ctrl = FlatnessController()
    state = VehicleState(0.0, (3.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    ctrl.reset(state)
    path = tmp_path / "flight.mcap"
    want = []
    with open(path, "wb") as f:
        w = FlightLogWriter(f, {"sysid": "1"})
        for k in range(200):
            # a vehicle drifting off the reference, so every observer has something to estimate
            t = k / 250.0
            state = VehicleState(t, (3.0 + 0.05 * t, 0.02 * t, 1.0 - 0.03 * t), (0.05, 0.02, -0.03),
                                 (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            r = ref.sample(t)
            ctrl.update(state, r, 1.0 / 250.0)
            values = controller_sample(state, r, 1.0 / 250.0, ctrl.record)
            assert len(values) == len(CONTROLLER_FIELDS)
            w.write_record(TOPIC, int(round(t * 1e6)), CONTROLLER_FIELDS, values)
            want.append([getattr(ctrl.record, n) for n in DISTURBANCE_ESTIMATE_FIELDS])
        w.close()
    cols = controller_series(str(path))
    arrays = plot_arrays(cols)
    np.testing.assert_array_equal(arrays["dist_est"], np.asarray(want))
    assert np.all(np.max(np.abs(arrays["dist_est"]), axis=0) > 0)
    assert arrays["u"].shape == (200, 4) and arrays["pos_enu_m"][0].tolist() == [3.0, 0.0, 1.0]
    assert iae_from_series(cols)["iae_m_s"] > 0
    paths = plot_flight(tmp_path / "png", **arrays)
    assert tmp_path / "png" / "disturbance.png" in paths
