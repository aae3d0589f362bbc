"""The shipped Foxglove layout (docs/foxglove/marscoax.json) is the builder's output, and every
topic and field it shows exists in a log the writer produces."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

from mcap.reader import make_reader

from gcs_tools.flightlog.foxglove_layout import LAYOUT_TOPICS, build_layout
from marscoax_base.controller_record import CONTROLLER_FIELDS
from tests.unit.test_flight_log import FakeClock, _write_flight

SHIPPED = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "marscoax.json"


def test_shipped_layout_is_the_builders_output():
    assert json.loads(SHIPPED.read_text()) == build_layout()


def test_every_plotted_field_and_topic_exists_in_a_written_log():
    text = SHIPPED.read_text()
    fields = set(re.findall(r'"/controller\.([A-Za-z0-9_]+)"', text))
    assert fields and fields <= set(CONTROLLER_FIELDS), fields - set(CONTROLLER_FIELDS)
    from autopilot.app import ESTIMATOR_FIELDS  # /estimator: written only on the estimate

    nav = set(re.findall(r'"/estimator\.([A-Za-z0-9_]+)"', text))
    assert {"est_z_m", "terrain_m"} <= nav <= set(ESTIMATOR_FIELDS), nav - set(ESTIMATOR_FIELDS)
    buf = io.BytesIO()
    w = _write_flight(buf, n=300, clock=FakeClock())
    w.write_planned_path(0, [(0.0, 0.0, 0.0), (3.0, 0.0, 2.0)])
    w.close()
    buf.seek(0)
    topics = {c.topic for c in make_reader(buf).get_summary().channels.values()}
    assert set(LAYOUT_TOPICS) <= topics, set(LAYOUT_TOPICS) - topics
