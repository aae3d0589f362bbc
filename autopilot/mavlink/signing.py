"""MAVLink 2 message signing for the ground link (``marscoax-autopilot --signing-key FILE``).

Key file: 32 raw bytes, or 64 hex digits, or any other text, taken as a passphrase whose
SHA-256 is the key — the rule MAVProxy's ``signing setup/key <passphrase>`` uses, so the same
passphrase works on both ends.

Policy with a key: every message the autopilot sends is signed; incoming commands, mission
writes, parameter writes and everything else must carry a valid signature, except a documented
read-only set that may stay unsigned (UNSIGNED_OK: heartbeats, parameter and mission *reads*,
time sync). Peers listed with ``--allow-unsigned HOST:PORT`` (e.g. a local MAVSDK API link:
MAVSDK cannot sign) are trusted without signatures. Rejected frames are counted
(``reject_count``/``badsig_count``) and reported by the app in STATUSTEXT.

Timestamps: outgoing timestamps (10 µs since 2015-01-01) must never go back, also across
restarts, and each peer stream's last timestamp is what replay protection compares with. Both
are persisted next to the key (``FILE.timestamps.json``) every few seconds and at exit.

``SigningMAVLink.check_signature`` verifies the signature *before* it advances a stream's
timestamp (pymavlink's own check advances it first, so one forged frame with a future
timestamp would lock the real sender out).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

EPOCH_2015_S = 1420070400
UNSIGNED_OK = frozenset({
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST,
    mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
    mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST,
    mavlink2.MAVLINK_MSG_ID_MISSION_ACK,
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
    mavlink2.MAVLINK_MSG_ID_TIMESYNC,
    mavlink2.MAVLINK_MSG_ID_RADIO_STATUS,
})
_SIGN_TS = struct.Struct("<IH")


class SigningError(ValueError):
    """The key file is unusable (the message names the file)."""


def load_key(path: Path) -> bytes:
    """The 32-byte secret key from ``path`` (see the module docstring for the formats)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SigningError(f"signing key {path}: {exc}") from exc
    if len(raw) == 32:
        return raw
    text = raw.decode("utf-8", errors="strict").strip() if raw else ""
    if not text:
        raise SigningError(f"signing key {path}: empty")
    try:
        key = bytes.fromhex(text)
        if len(key) == 32:
            return key
    except ValueError:
        pass
    return hashlib.sha256(text.encode("utf-8")).digest()


def now_timestamp() -> int:
    """MAVLink signing timestamp for the wall clock now (10 µs units since 2015-01-01)."""
    return int((time.time() - EPOCH_2015_S) * 100_000)


@dataclass
class TimestampStore:
    """Persisted signing timestamps (outgoing and per incoming stream)."""

    path: Path

    def load(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        try:
            doc = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return 0, {}
        streams = {}
        for k, v in doc.get("streams", {}).items():
            try:
                a, b, c = (int(x) for x in k.split(","))
                streams[(a, b, c)] = int(v)
            except ValueError:
                continue
        return int(doc.get("tx", 0)), streams

    def save(self, tx: int, streams: dict[tuple[int, int, int], int]) -> None:
        doc = {"tx": tx, "streams": {f"{a},{b},{c}": v for (a, b, c), v in streams.items()}}
        tmp = self.path.with_suffix(self.path.suffix + ".tmp")
        tmp.write_text(json.dumps(doc))
        os.replace(tmp, self.path)


class SigningMAVLink(mavlink2.MAVLink):  # type: ignore[misc]
    """pymavlink codec whose signature check verifies before it trusts the timestamp."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        tlow, thigh = _SIGN_TS.unpack(bytes(msgbuf[-12:-6]))
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        expected = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return False
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return False  # replayed or reordered
        if last is None and timestamp + 6_000_000 < self.signing.timestamp:
            return False  # a "new" stream more than a minute in the past
        self.signing.stream_timestamps[stream] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        return True


class GroundSigning:
    """Signing state of one ground link: the codec to use and the persistence of timestamps."""

    SAVE_PERIOD_S = 5.0

    def __init__(self, key_path: Path, sysid: int, compid: int,
                 trusted_peers: frozenset[tuple[str, int]] = frozenset(), link_id: int = 0) -> None:
        self.key = load_key(key_path)
        self.store = TimestampStore(key_path.with_name(key_path.name + ".timestamps.json"))
        self.trusted_peers = trusted_peers
        self.trusted_now = False
        self.mav = SigningMAVLink(None, srcSystem=sysid, srcComponent=compid)
        tx, streams = self.store.load()
        s = self.mav.signing
        s.secret_key = self.key
        s.link_id = link_id
        s.sign_outgoing = True
        s.timestamp = max(tx + 1, now_timestamp())
        s.stream_timestamps = streams
        s.allow_unsigned_callback = self._allow_unsigned
        self._last_save = 0.0

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        return self.trusted_now or msg_id in UNSIGNED_OK

    def set_sender(self, addr: tuple[str, int]) -> None:
        """Called before each datagram is decoded: is its sender trusted unsigned?"""
        self.trusted_now = addr in self.trusted_peers

    @property
    def rejected(self) -> int:
        return int(self.mav.signing.reject_count)

    def refused(self) -> int:
        """Frames refused so far: unsigned where a signature is needed, or a bad signature."""
        s = self.mav.signing
        return int(s.reject_count) + int(s.badsig_count)

    def counters(self) -> dict[str, int]:
        s = self.mav.signing
        return {"goodsig": int(s.goodsig_count), "badsig": int(s.badsig_count),
                "unsigned_accepted": int(s.unsigned_count), "rejected": int(s.reject_count)}

    def maybe_save(self, now_s: float, force: bool = False) -> None:
        if force or now_s - self._last_save >= self.SAVE_PERIOD_S:
            self._last_save = now_s
            self.store.save(int(self.mav.signing.timestamp), dict(self.mav.signing.stream_timestamps))


class RejectNotices:
    """Who to tell, and when, that their frames were refused (a unicast STATUSTEXT).

    The periodic broadcast report reaches every peer at most every ``broadcast_period_s``; a
    sender whose frames were just refused would often finish its request before the next one,
    and a ground tool could then only say "no answer". So the refused sender itself is told at
    once, at most every ``per_peer_period_s``, with two bounds against a flood from fresh
    addresses: at most ``max_per_s`` notices a second in all, and a table of at most
    ``capacity`` addresses (cleared when full: forgetting only makes a notice come earlier).
    """

    def __init__(self, per_peer_period_s: float = 5.0, max_per_s: float = 2.0, capacity: int = 64) -> None:
        self.per_peer_period_s = per_peer_period_s
        self.min_gap_s = 1.0 / max_per_s
        self.capacity = capacity
        self._told: dict[tuple[str, int], float] = {}
        self._last_s = float("-inf")
        self.sent = 0
        self.suppressed = 0

    def should_tell(self, addr: tuple[str, int], now_s: float) -> bool:
        """``addr``'s frames were refused at ``now_s`` (monotonic s): send it a notice now?"""
        last = self._told.get(addr)
        if last is not None and now_s - last < self.per_peer_period_s:
            return False
        if now_s - self._last_s < self.min_gap_s:
            self.suppressed += 1
            return False
        if len(self._told) >= self.capacity:
            self._told.clear()
        self._told[addr] = now_s
        self._last_s = now_s
        self.sent += 1
        return True
