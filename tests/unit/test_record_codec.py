"""Fixed-layout log records as CDR (gcs_tools.flightlog.record_codec), and logs from before
(JSON records) still read the same."""

from __future__ import annotations

import json
import math
import struct

import pytest
from mcap.writer import Writer

from gcs_tools.flightlog.log_tools import controller_series
from gcs_tools.flightlog.record_codec import decode_record, encode_record, record_size, ros2msg_schema

FIELDS = ("x_m", "y_m", "u1")


def test_round_trip_keeps_every_value_and_nan_and_the_stamp():
    vals = (1.5, -2.25e-300, math.nan)
    data = encode_record(12_345_678, vals)
    assert len(data) == record_size(3) == 4 + 8 + 8 + 24
    assert data[:4] == b"\x00\x01\x00\x00"
    assert struct.unpack_from("<qiI", data, 4) == (12_345_678, 12, 345_678_000)
    t_us, got = decode_record("cdr", FIELDS, data)
    assert t_us == 12_345_678 and got[:2] == vals[:2] and math.isnan(got[2])


def test_bytes_that_do_not_fit_the_layout_are_refused():
    data = encode_record(0, (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="CDR record"):
        decode_record("cdr", FIELDS[:2], data)
    with pytest.raises(ValueError, match="CDR record"):
        decode_record("cdr", FIELDS, b"\x01\x00\x00\x00" + data[4:])  # big-endian header


def test_json_records_of_older_logs_decode_with_missing_null_and_nan_literal_as_nan():
    t, vals = decode_record("json", FIELDS, b'{"t_us": 7, "x_m": 1, "y_m": null}')
    assert t == 7 and vals[0] == 1.0 and math.isnan(vals[1]) and math.isnan(vals[2])
    t, vals = decode_record("json", FIELDS, b'{"t_us": 8, "x_m": NaN, "y_m": 2.5, "u1": 3}')
    assert t == 8 and math.isnan(vals[0]) and vals[1:] == (2.5, 3.0)


def test_schema_names_each_field_in_order_with_its_time_dependency():
    text = ros2msg_schema(FIELDS)
    head, dep = text.split("=" * 80 + "\n")
    assert head.splitlines() == ["int64 t_us", "builtin_interfaces/Time timestamp",
                                 "float64 x_m", "float64 y_m", "float64 u1"]
    assert dep.splitlines() == ["MSG: builtin_interfaces/Time", "int32 sec", "uint32 nanosec"]


def test_a_log_with_json_records_from_before_reads_the_same_columns(tmp_path):
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("marscoax.controller", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/controller", "json", sid, {"fields": ",".join(FIELDS)})
        for k in range(5):
            body = {"t_us": k * 4000, "timestamp": {"sec": 0, "nsec": k * 4_000_000},
                    "x_m": 0.5 * k, "y_m": None if k == 2 else -1.0, "u1": 3.71}
            w.add_message(cid, k * 4_000_000, json.dumps(body).encode(), k * 4_000_000)
        w.finish()
    cols = controller_series(str(path))
    assert cols["t_us"] == [0, 4000, 8000, 12000, 16000]
    assert cols["x_m"] == [0.0, 0.5, 1.0, 1.5, 2.0] and cols["u1"] == [3.71] * 5
    assert math.isnan(cols["y_m"][2]) and cols["y_m"][3] == -1.0
