"""Zenoh telemetry bridge embedded in the autopilot (design §5).

Why it looks like this: the autopilot must not pay for logging inside its control loop (the
lockstep step is ~100-200 us; logging may add at most ~10 %). So the hot-path methods only
append a tuple to a bounded in-memory queue - O(1), no JSON, no struct packing, no Zenoh call -
and a background thread drains the queues every ``period_s`` (20 ms; the autopilot sets 100 ms
while its simulator runs lockstep, docs/logging.md §6b) and puts *batches* on Zenoh. A full
queue drops the new item and counts it (``stats()``); the caller never blocks.
Batch puts use congestion control BLOCK (the drain thread waits for a congested link rather
than Zenoh dropping batches unseen), JSON telemetry DROP.

Hot path (called from the control loop):

* ``tap(t_us, link, direction, raw)`` - every MAVLink frame the autopilot sends/receives, raw
  wire bytes of one message, ``link`` in ('hil', 'gcs'), ``direction`` in ('rx', 'tx').
* ``record(topic, t_us, values)`` - a fixed-layout float record declared once with
  ``declare_record(topic, field_names)`` (e.g. 'controller' at the control rate, holding the
  reference and the state the controller used so the IAE of (H.4) can be recomputed from a log;
  its layout is ``marscoax_base.controller_record.CONTROLLER_FIELDS``, the names the log tools read).
* ``publish(topic, t_us, data)`` - low-rate JSON telemetry (pose, velocity, attitude, mission,
  status at ~10-50 Hz). ``data`` is kept by reference until drained: pass a fresh dict.

Key space (``S`` = MAVLink system id = instance + 1):

* ``marscoax/S/<topic>`` - JSON telemetry, one sample per put, encoding application/json:
  ``{"schema": "marscoax.<topic>/1", "t_us": <sim time us>, **data}``.
* ``marscoax/S/tap/mavlink`` - raw MAVLink frame batches (binary, below). The bridge does not
  decode MAVLink (that would cost the autopilot CPU): ``marscoax-logger`` decodes the batches
  and republishes each message as JSON on ``marscoax/S/mavlink/<MSGNAME>``.
* ``marscoax/S/tap/<record>`` - record batches (binary, below).
* ``marscoax/S/alive`` - liveliness token while the bridge runs.
* ``marscoax/S/logger/ack`` - (subscribed, ``on_logger_ack``) the logger's acknowledgement of
  the last frame batch it wrote, ``{"seq": N, ...}``; ``last_frame_seq()`` is ours.
* ``marscoax/S/status`` - queryable answered with JSON from ``status_provider()`` (called in a
  Zenoh thread: it must return a snapshot dict, e.g. current status and mission).

The binary batch formats of the tap keys are ``marscoax_base.zenoh_batch`` (shared with the logger,
which must not import this bridge).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Any

from marscoax_base.json_safe import dumps
from marscoax_base.zenoh_batch import encode_frame_batch, encode_record_batch

# Keep a batch well under Zenoh's default fragmentation-free size.
MAX_BATCH_ITEMS = 2000


def telemetry_json(topic: str, t_us: int, data: dict[str, Any]) -> bytes:
    """The JSON payload of ``marscoax/S/<topic>`` (NaN/inf become null: JSON has none)."""
    body = {"schema": f"marscoax.{topic}/1", "t_us": int(t_us)}
    body.update(data)
    return dumps(body)


def key_prefix(sysid: int) -> str:
    return f"marscoax/{sysid}"


class ZenohBridge:
    """Bounded-queue Zenoh publisher for one vehicle (see the module docstring).

    Parameters
    ----------
    sysid : MAVLink system id (instance + 1), the second key segment.
    config : ``zenoh.Config`` used by ``start()`` to open a session, or None with ``session``.
    session : an already open Zenoh session to use (not closed by ``close()``).
    status_provider : ``() -> dict`` answering ``marscoax/S/status`` queries.
    queue_len : bound of each queue (frames, each record topic, JSON).
    period_s : drain period of the background thread.
    """

    def __init__(self, sysid: int, config: Any = None, *, session: Any = None,
                 status_provider: Callable[[], dict[str, Any]] | None = None,
                 queue_len: int = 20000, period_s: float = 0.02) -> None:
        self.sysid = sysid
        self._config = config
        self._session = session
        self._own_session = session is None
        self._status_provider = status_provider
        self._queue_len = queue_len
        self._period_s = period_s
        self._frames: deque[tuple[int, str, str, bytes]] = deque()
        self._records: dict[str, deque[tuple[int, tuple[float, ...]]]] = {}
        self._fields: dict[str, tuple[str, ...]] = {}
        self._json: deque[tuple[str, int, dict[str, Any]]] = deque()
        self._dropped = {"frames": 0, "records": 0, "json": 0}
        self._published = {"frames": 0, "records": 0, "json": 0, "batches": 0}
        self._publish_errors = 0
        self._seq: dict[str, int] = {}
        self._frames_key = f"{key_prefix(sysid)}/tap/mavlink"
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._drain_lock = threading.Lock()
        self._publishers: dict[str, Any] = {}
        self._token: Any = None
        self._queryable: Any = None
        self._watchers: list[Any] = []

    # ---- hot path: O(1) appends only -------------------------------------------------------
    def tap(self, t_us: int, link: str, direction: str, raw: bytes) -> None:
        """Queue one MAVLink frame (raw wire bytes) seen on ``link`` in ``direction``."""
        q = self._frames
        if len(q) < self._queue_len:
            q.append((t_us, link, direction, raw))
        else:
            self._dropped["frames"] += 1

    def record(self, topic: str, t_us: int, values: tuple[float, ...]) -> None:
        """Queue one record of a topic declared with ``declare_record``."""
        q = self._records.get(topic)
        if q is not None and len(q) < self._queue_len:
            q.append((t_us, values))
        else:
            self._dropped["records"] += 1

    def publish(self, topic: str, t_us: int, data: dict[str, Any]) -> None:
        """Queue one JSON telemetry sample for ``marscoax/S/<topic>``."""
        q = self._json
        if len(q) < self._queue_len:
            q.append((topic, t_us, data))
            self._wake.set()  # low-rate telemetry goes out at once, not at the next batch tick
        else:
            self._dropped["json"] += 1

    # ---- setup ----------------------------------------------------------------------------
    def set_period(self, period_s: float) -> None:
        """Drain every ``period_s`` from the next drain on (the thread reads it each time)."""
        if not period_s > 0:
            raise ValueError("period_s > 0 required")
        self._period_s = period_s

    def declare_record(self, topic: str, field_names: tuple[str, ...]) -> None:
        """Declare the float layout of ``topic`` (once, before ``record``)."""
        if topic == "mavlink":
            raise ValueError("'mavlink' is the frame tap's key")
        if topic in self._fields and self._fields[topic] != tuple(field_names):
            raise ValueError(f"record {topic!r} already declared with other fields")
        self._fields[topic] = tuple(field_names)
        self._records.setdefault(topic, deque())

    def start(self) -> ZenohBridge:
        """Open the session (unless given), declare liveliness and status, start draining."""
        if self._thread is not None:
            return self
        if self._session is None:
            import zenoh

            try:
                self._session = zenoh.open(self._config if self._config is not None else zenoh.Config())
            except zenoh.ZError as exc:  # e.g. the listen port is taken: say so, no traceback
                raise OSError(f"cannot open the Zenoh session for sysid {self.sysid} ({exc}); is another "
                              f"autopilot running on this instance?") from exc
        prefix = key_prefix(self.sysid)
        self._token = self._session.liveliness().declare_token(f"{prefix}/alive")
        if self._status_provider is not None:
            self._queryable = self._session.declare_queryable(f"{prefix}/status", self._answer_status)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"zenoh-bridge-{self.sysid}", daemon=True)
        self._thread.start()
        return self

    def __enter__(self) -> ZenohBridge:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the thread, flush what is queued, undeclare, close an owned session."""
        if self._thread is not None:
            self._stop.set()
            self._wake.set()
            self._thread.join()
            self._thread = None
        if self._session is not None:
            self.drain()
            for entity in (self._queryable, self._token, *self._watchers, *self._publishers.values()):
                if entity is not None:
                    try:
                        entity.undeclare()
                    except Exception:  # already gone with the session
                        pass
            self._publishers.clear()
            self._queryable = self._token = None
            if self._own_session:
                self._session.close()
                self._session = None

    def watch_token(self, suffix: str = "logger") -> Callable[[], bool]:
        """Follow the liveliness token ``marscoax/S/<suffix>`` (e.g. the logger's); returns a
        cheap ``() -> bool`` that says whether it is alive now. Setup time only."""
        import zenoh

        if self._session is None:
            raise RuntimeError("start() the bridge first")
        alive = [False]

        def _on_token(sample: Any) -> None:
            alive[0] = sample.kind == zenoh.SampleKind.PUT

        key = f"{key_prefix(self.sysid)}/{suffix}"
        self._watchers.append(self._session.liveliness().declare_subscriber(key, _on_token, history=True))
        return lambda: alive[0]

    def on_logger_ack(self, callback: Callable[[int], None]) -> None:
        """Call ``callback(seq)`` (in a Zenoh thread) for every ``marscoax/S/logger/ack``: the
        logger has written frame batch ``seq`` (``autopilot.io.log_pacer``). Setup time only."""
        import json

        if self._session is None:
            raise RuntimeError("start() the bridge first")

        def _on_ack(sample: Any) -> None:
            try:
                seq = json.loads(sample.payload.to_bytes())["seq"]
                if isinstance(seq, int) and 0 <= seq < 1 << 32:
                    callback(seq)
            except Exception:  # a malformed ack is ignored, never raised into Zenoh
                pass

        self._watchers.append(self._session.declare_subscriber(f"{key_prefix(self.sysid)}/logger/ack", _on_ack))

    def last_frame_seq(self) -> int | None:
        """seq of the last frame batch put on ``tap/mavlink`` (None before the first)."""
        nxt = self._seq.get(self._frames_key)
        return None if nxt is None else (nxt - 1) & 0xFFFFFFFF

    def wait_for_token(self, suffix: str = "logger", timeout_s: float = 10.0) -> bool:
        """Block (setup time only, never in the loop) until the liveliness token
        ``marscoax/S/<suffix>`` exists, e.g. the logger's; False on timeout."""
        import time

        if self._session is None:
            raise RuntimeError("start() the bridge first")
        key = f"{key_prefix(self.sysid)}/{suffix}"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            wait = max(0.05, min(0.5, deadline - time.monotonic()))
            if any(r.ok is not None for r in self._session.liveliness().get(key, timeout=wait)):
                return True
            time.sleep(0.05)
        return False

    def stats(self) -> dict[str, int]:
        """Counts: published_* (items and batches), dropped_* and queued (not yet drained)."""
        queued = len(self._frames) + len(self._json) + sum(len(q) for q in self._records.values())
        out = {f"published_{k}": v for k, v in self._published.items()}
        out.update({f"dropped_{k}": v for k, v in self._dropped.items()})
        out["queued"] = queued
        out["publish_errors"] = self._publish_errors
        return out

    # ---- background -----------------------------------------------------------------------
    def _run(self) -> None:
        # Batches (frames, records) every period_s; JSON telemetry wakes the thread early.
        while not self._stop.is_set():
            self._wake.wait(self._period_s)
            self._wake.clear()
            if self._stop.is_set():
                break
            self.drain()

    def drain(self) -> None:
        """Publish everything queued now (called by the thread; ``close()`` calls it last)."""
        with self._drain_lock:
            prefix = key_prefix(self.sysid)
            frames = _take(self._frames)
            for i in range(0, len(frames), MAX_BATCH_ITEMS):
                chunk = frames[i:i + MAX_BATCH_ITEMS]
                key = self._frames_key
                if self._put(key, encode_frame_batch(self._next_seq(key), chunk), binary=True):
                    self._published["frames"] += len(chunk)
            for topic, q in self._records.items():
                recs = _take(q)
                for i in range(0, len(recs), MAX_BATCH_ITEMS):
                    chunk = recs[i:i + MAX_BATCH_ITEMS]
                    key = f"{prefix}/tap/{topic}"
                    payload = encode_record_batch(self._next_seq(key), self._fields[topic], chunk)
                    if self._put(key, payload, binary=True):
                        self._published["records"] += len(chunk)
            for topic, t_us, data in _take(self._json):
                if self._put(f"{prefix}/{topic}", telemetry_json(topic, t_us, data), binary=False):
                    self._published["json"] += 1

    def _next_seq(self, key: str) -> int:
        seq = self._seq.get(key, 0)
        self._seq[key] = seq + 1
        return seq

    def _put(self, key: str, payload: bytes, binary: bool) -> bool:
        import zenoh

        try:
            pub = self._publishers.get(key)
            if pub is None:
                enc = zenoh.Encoding.APPLICATION_OCTET_STREAM if binary else zenoh.Encoding.APPLICATION_JSON
                # Batches block this thread (never the control loop) when the link is congested,
                # instead of Zenoh dropping them after 1 ms unseen: the only loss is then our
                # bounded queue's, counted in stats(). Live JSON telemetry may drop (stale is useless).
                cc = zenoh.CongestionControl.BLOCK if binary else zenoh.CongestionControl.DROP
                pub = self._session.declare_publisher(key, encoding=enc, congestion_control=cc)
                self._publishers[key] = pub
            pub.put(payload)
        except Exception:  # a closed or failing session must not kill the drain thread
            self._publish_errors += 1
            return False
        self._published["batches"] += 1
        return True

    def _answer_status(self, query: Any) -> None:
        try:
            status = self._status_provider() if self._status_provider else {}
            query.reply(query.key_expr, telemetry_json("status", int(status.get("t_us", 0)), status))
        except Exception as exc:  # report to the asker, never into Zenoh's thread
            query.reply_err(str(exc).encode())


def _take(q: deque[Any]) -> list[Any]:
    # popleft until empty: safe against a concurrent append from the control loop.
    out = []
    try:
        while True:
            out.append(q.popleft())
    except IndexError:
        pass
    return out
