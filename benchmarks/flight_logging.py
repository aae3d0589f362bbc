"""What a complete flight log costs: the logger's CPU per message, and lockstep speed with and
without it (docs/logging.md).

1. Flies the 50 s H.3 reference twice as real processes in lockstep, in this run: sim +
   autopilot alone (no Zenoh, nothing to wait for), then sim + autopilot + logger
   (``marscoax demo --paper h3``: the autopilot paces itself on the logger's acks, so the log is
   complete). Prints both real-time factors and their ratio, and whether the processes flew
   their compiled steps (they do when the disk cache holds them: ``marscoax demo --jit-build``
   once; docs/design.md §4.1; "not built" otherwise).
2. Takes the log the second flight wrote, turns it back into the Zenoh samples the autopilot
   published (frame batches as the bridge batches them, controller record batches, telemetry)
   and feeds them to the logger's ``VehicleLogger`` in this process, timed: the logger's CPU per
   logged message and per frame, and the split between decoding, JSON and the MCAP writer.

Asserts nothing; prints figures. Run from a checkout:

    python benchmarks/flight_logging.py [--runs N]

(Not ``benchmarks/logging.py``: a script of that name would shadow the standard library.)
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.sitl_rtf import two_process_flight  # noqa: E402
from gcs_tools.flightlog.record_codec import decode_record  # noqa: E402


def flight_with_logger(logs: Path, instance: int = 43) -> dict:
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "demo", "--paper", "h3", "--json",
                          "--no-progress", "--instance", str(instance), "--logs", str(logs)],
                         capture_output=True, text=True, cwd=ROOT, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def samples_from_log(path: Path, frames_per_batch: int = 8) -> list[tuple[str, bytes]]:
    """The Zenoh samples (key, payload) that would have produced ``path``'s frames and records."""
    from mcap.reader import make_reader

    from marscoax_base.zenoh_batch import encode_frame_batch, encode_record_batch

    frames: list[tuple[int, str, str, bytes]] = []
    records: dict[str, tuple[tuple[str, ...], list[tuple[int, tuple[float, ...]]]]] = {}
    telemetry: list[tuple[int, str, bytes]] = []
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(log_time_order=True):
            t_us = msg.log_time // 1000
            if ch.topic.endswith("/raw"):
                frames.append((t_us, ch.metadata["link"], ch.metadata["direction"], bytes(msg.data)))
            elif ch.metadata.get("zenoh_key", "").startswith("tap/") and "fields" in ch.metadata:
                fields = tuple(ch.metadata["fields"].split(","))
                _t, values = decode_record(ch.message_encoding, fields, msg.data)
                records.setdefault(ch.metadata["zenoh_key"], (fields, []))[1].append((t_us, values))
            elif ch.topic.startswith("/telemetry/"):
                telemetry.append((t_us, ch.metadata["zenoh_key"], bytes(msg.data)))
    prefix = "marscoax/1/"
    out: list[tuple[int, str, bytes]] = []
    for seq, k in enumerate(range(0, len(frames), frames_per_batch)):
        batch = frames[k:k + frames_per_batch]
        out.append((batch[0][0], prefix + "tap/mavlink", encode_frame_batch(seq, batch)))
    for key, (fields, recs) in records.items():
        for seq, k in enumerate(range(0, len(recs), 4)):
            out.append((recs[k][0], prefix + key, encode_record_batch(seq, fields, recs[k:k + 4])))
    out += [(t, prefix + key, payload) for t, key, payload in telemetry]
    out.sort(key=lambda s: s[0])
    return [(key, payload) for _, key, payload in out]


_MEASURE = """
import io, json, pickle, sys, time
sys.path.insert(0, sys.argv[1])
from gcs_tools.flightlog.flight_log import FlightLogWriter
from gcs_tools.flightlog.logger import VehicleLogger
samples = pickle.load(open(sys.argv[2], "rb"))
buf = io.BytesIO()
w = FlightLogWriter(buf, {"sysid": "1"})
v = VehicleLogger(1, w, None, ())
t0 = time.process_time()
for key, payload in samples:
    v.handle(key, payload)
v.close()
cpu = time.process_time() - t0
print(json.dumps({"cpu_s": cpu, "messages": sum(w.counts.values()), "samples": len(samples),
                  "frames": sum(n for t, n in w.counts.items() if t.endswith("/raw")),
                  "bad_samples": v.bad_samples, "bad_frames": v.bad_frames, "file_bytes": len(buf.getvalue())}))
"""


def logger_cost(tree: Path, samples: list[tuple[str, bytes]]) -> dict:
    """The logger of checkout ``tree`` (this one, or e.g. the previous main) on ``samples``, in a
    fresh process: CPU per logged message and per frame."""
    import pickle

    with tempfile.NamedTemporaryFile(suffix=".pkl") as f:
        pickle.dump(samples, f)
        f.flush()
        out = subprocess.run([sys.executable, "-c", _MEASURE, str(tree), f.name], capture_output=True,
                             text=True, check=True, timeout=600, env={**os.environ, "PYTHONPATH": str(tree)})
    cost = json.loads(out.stdout)
    cost["us_per_message"] = cost["cpu_s"] / cost["messages"] * 1e6
    cost["us_per_frame"] = cost["cpu_s"] / max(cost["frames"], 1) * 1e6
    return cost


def split(samples: list[tuple[str, bytes]], n: int = 20000) -> dict:
    """µs per frame of the parts: decode, JSON of the decoded dict, one MCAP message."""
    import foxglove

    from marscoax_base.json_safe import dumps
    from marscoax_base.mavlink_codec import FrameDecoder
    from marscoax_base.zenoh_batch import decode_frame_batch

    raws = [raw for key, p in samples if key.endswith("tap/mavlink") for _, _, _, raw in decode_frame_batch(p)[1]]
    raws = (raws * (n // max(len(raws), 1) + 1))[:n]
    dec = FrameDecoder()
    t0 = time.perf_counter()
    dicts = [dec.decode(r)[2] for r in raws]
    t_dec = (time.perf_counter() - t0) / n * 1e6
    t0 = time.perf_counter()
    for d in dicts:
        dumps(d)
    t_json = (time.perf_counter() - t0) / n * 1e6
    ctx = foxglove.Context()
    w = foxglove.open_mcap(io.BytesIO(), context=ctx, writer_options=foxglove.mcap.MCAPWriteOptions(
        compression_threads=0))
    ch = ctx._create_channel("/raw", message_encoding="mavlink2", schema=None, metadata={})
    t0 = time.perf_counter()
    for k, r in enumerate(raws):
        ch.log(r, k * 1000)
    t_mcap = (time.perf_counter() - t0) / n * 1e6
    w.close()
    from pymavlink.dialects.v20 import common as mavlink2
    mav = mavlink2.MAVLink(None, 255, 190)
    t0 = time.perf_counter()
    for r in raws[: n // 4]:
        mav.decode(bytearray(r)).to_dict()
    t_pymav = (time.perf_counter() - t0) / (n // 4) * 1e6
    return {"decode_us": t_dec, "pymavlink_decode_to_dict_us": t_pymav, "json_us": t_json,
            "mcap_message_us": t_mcap}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=1, help="flights of each kind (figures per run)")
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout (e.g. the previous main): its logger on the same samples")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at start")
    with tempfile.TemporaryDirectory() as tmp:
        for run in range(args.runs):
            bare = two_process_flight(instance=42)
            logged = flight_with_logger(Path(tmp), instance=43)
            ratio = logged["rtf"] / bare["rtf"]
            print(f"run {run + 1}: H.3 lockstep, sim + autopilot: {bare['rtf']:.1f}x "
                  f"real time; with the logger (complete log, {logged['log_messages']} messages): "
                  f"{logged['rtf']:.1f}x; ratio {ratio:.2f}; IAE {bare.get('iae_m_s', float('nan')):.4f} vs "
                  f"{logged['iae_m_s']:.4f} m*s; compiled controller: "
                  f"{(bare.get('control_jit') or {}).get('status')} / {logged.get('compiled_controller')}")
        log = Path(tmp) / Path(logged["log"]).name
        if not log.exists():
            log = Path(logged["log"])
        samples = samples_from_log(log)
        cost = logger_cost(ROOT, samples)
        print(f"logger in process on that flight's {cost['samples']} samples: {cost['messages']} messages "
              f"({cost['frames']} frames) in {cost['cpu_s']:.2f} s CPU = {cost['us_per_message']:.2f} us "
              f"per message, {cost['us_per_frame']:.2f} us per frame; bad samples {cost['bad_samples']}, "
              f"bad frames {cost['bad_frames']}; {cost['file_bytes'] / 1e6:.1f} MB")
        if args.baseline is not None:
            base = logger_cost(args.baseline, samples)
            print(f"baseline logger ({args.baseline}) on the same samples: {base['messages']} messages in "
                  f"{base['cpu_s']:.2f} s CPU = {base['us_per_message']:.2f} us per message; this tree "
                  f"is {base['cpu_s'] / cost['cpu_s']:.1f}x faster")
        parts = split(samples)
        print("per frame: " + ", ".join(f"{k} {v:.2f}" for k, v in parts.items()))


if __name__ == "__main__":
    main()
