"""Fixed-layout log records as CDR (gcs_tools.flightlog.record_codec), and logs from before
(JSON records) still read the same."""

from __future__ import annotations

import json
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer

from gcs_tools.flightlog.flight_log import FlightLogWriter
from gcs_tools.flightlog.log_tools import controller_series
from gcs_tools.flightlog.record_codec import (
    decode_record,
    encode_record,
    encode_record_raw,
    record_size,
    ros2msg_schema,
    unpack_doubles,
)
from marscoax_base.controller_record import CONTROLLER_FIELDS, TOPIC
from marscoax_base.zenoh_batch import (
    BatchFormatError,
    decode_record_batch,
    decode_record_batch_raw,
    encode_record_batch,
)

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


@settings(max_examples=200, deadline=None)
@given(t_us=st.integers(0, 2**31 * 10**6 - 10),  # the CDR stamp's int32 seconds
       recs=st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=3, max_size=3),
                     min_size=0, max_size=6))
def test_raw_record_path_gives_the_same_values_and_cdr_bytes(t_us, recs):
    """The logger's path (rows left as wire bytes, ``encode_record_raw``) and the unpacking one
    (``decode_record_batch`` + ``encode_record``) agree to the bit, NaN payloads included."""
    batch = encode_record_batch(9, FIELDS, [(t_us + k, tuple(v)) for k, v in enumerate(recs)])
    seq, names, rows = decode_record_batch_raw(batch)
    seq2, names2, unpacked = decode_record_batch(batch)
    assert (seq, names) == (seq2, names2) == (9, FIELDS) and len(rows) == len(unpacked) == len(recs)
    for (t_raw, doubles), (t_val, values) in zip(rows, unpacked, strict=True):
        assert t_raw == t_val
        assert doubles == struct.pack("<3d", *values)
        assert struct.pack("<3d", *unpack_doubles(doubles)) == doubles
        assert encode_record_raw(t_raw, doubles) == encode_record(t_val, values)
    for cut in (1, 8):  # a truncated batch is refused by both
        if recs:
            with pytest.raises(BatchFormatError):
                decode_record_batch_raw(batch[:-cut])


def test_writer_stores_raw_and_unpacked_records_alike(tmp_path):
    """FlightLogWriter.write_record_raw writes what write_record writes (and derives /pose)."""
    n = len(CONTROLLER_FIELDS)
    outs = []
    for raw in (False, True):
        path = tmp_path / f"{raw}.mcap"
        with open(path, "wb") as f:
            w = FlightLogWriter(f, {"sysid": "1"})
            for k in range(60):
                values = tuple(0.01 * k + i for i in range(n))
                if raw:
                    w.write_record_raw(TOPIC, 4000 * k, CONTROLLER_FIELDS, struct.pack(f"<{n}d", *values))
                else:
                    w.write_record(TOPIC, 4000 * k, CONTROLLER_FIELDS, values)
            with pytest.raises(ValueError):
                w.write_record_raw(TOPIC, 0, CONTROLLER_FIELDS, b"\x00" * 8)
            w.close()
        with open(path, "rb") as f:
            outs.append([(c.topic, m.log_time, bytes(m.data)) for _, c, m in make_reader(f).iter_messages()])
    assert outs[0] == outs[1]
    assert {t for t, _, _ in outs[0]} >= {"/controller", "/pose", "/tf"}
