"""Fuzz both MAVLink links during a lockstep H.3 flight and account for every hostile datagram.

Starts ``python -m sitl`` (lockstep, paper gusts, ``--duration-s 50.004`` so it stops one step
after the autopilot's last scored step) and ``python -m autopilot --paper h3 --no-zenoh``, then
sends pre-built hostile datagrams to three sockets: the sim's HIL port (4560+N), the
autopilot's HIL socket (4660+N; from its start line) and the autopilot's ground port
(18570+N). Both HIL sockets are connect()ed to their peer, so the kernel drops the hostile
datagrams sent to them: they must count nothing at all. On the ground port each hostile
datagram holds at most one frame, so its effect is exactly one count:

* malformed (random bytes, truncated, CRC-corrupted, wrong length byte, garbage around a
  truncated frame): one ``rejected`` (the stateless framer counts one garbage run);
* valid but foreign (wrong sysid; NaN/Inf fields): one ``foreign`` on the HIL sockets;
* valid, right target (ground link only: COMMAND_LONG / PARAM_SET / MISSION_* with NaN/Inf,
  commands addressed to another system): one ``rx_messages`` on the ground link, and the
  flight must not change;
* ``replay`` (opt-in, ``--replay KIND``): right-sysid HIL frames from a foreign address:
  stale HIL_ACTUATOR_CONTROLS (old time_usec) to the sim, a replayed old ODOMETRY, or an
  ODOMETRY with NaN/Inf fields, to the autopilot.

The sender paces itself on the receivers' queue (``/proc/net/udp`` rx_queue) and reads the
kernel's per-socket ``drops`` so "received" is exact. Prints the figures as JSON::

    python benchmarks/fuzz.py --datagrams 100000 [--replay KIND] [--instance 42]
"""

from __future__ import annotations

import argparse
import json
import math
import random
import re
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from marscoax_base.wire import (  # noqa: E402
    ACTUATOR_ARMED_FLAG,
    ACTUATOR_LOCKSTEP_FLAG,
    AUTOPILOT_COMPONENT_ID,
    SIM_COMPONENT_ID,
    hil_port,
)
from tests.integration.harness import Procs, free_instances, processes  # noqa: E402

NAN, INF = math.nan, math.inf
TARGETS = ("sim", "ap_hil", "ground")
CONNECTED = ("sim", "ap_hil")  # connect()ed to their one peer
AP_LINE = re.compile(r"from UDP port (\d+); ground link on [\d.]+:(\d+)")
SIM_LINE = re.compile(r"stopped at t=([\d.]+)s frames=(\d+) resends=(\d+) rx=(\d+) rejected=(\d+) "
                      r"foreign=(\d+) stale=(\d+)")
BAD_FLOATS = (NAN, INF, -INF, 3.4e38, -3.4e38)


@dataclass(slots=True)
class Hostile:
    """Pre-built datagrams for one target with what each one must count as."""

    target: str
    datagrams: list[bytes] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)      # malformed | foreign | valid | replay

    def add(self, kind: str, data: bytes) -> None:
        self.datagrams.append(data)
        self.kinds.append(kind)

    def count(self, kind: str) -> int:
        return sum(1 for k in self.kinds if k == kind)


def _codec(sysid: int, compid: int, rng: random.Random) -> Any:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = rng.randrange(256)  # out-of-order / replayed sequence numbers
    return mav


def _f(rng: random.Random) -> float:
    return rng.choice(BAD_FLOATS) if rng.random() < 0.7 else rng.uniform(-1e3, 1e3)


def _hil_frame(rng: random.Random, sysid: int, compid: int, to: str, t_us: int | None = None) -> bytes:
    """A valid HIL-side frame (what the receiver of ``to`` parses), NaN/Inf-laden."""
    mav = _codec(sysid, compid, rng)
    t = rng.randrange(0, 60_000_000) if t_us is None else t_us
    if to == "sim":
        choice = rng.randrange(3)
        if choice == 0:
            msg = mav.hil_actuator_controls_encode(t, [_f(rng) for _ in range(16)], rng.randrange(256), 1)
        elif choice == 1:
            msg = mav.heartbeat_encode(rng.randrange(256), rng.randrange(256), 0, 0, 4)
        else:
            msg = mav.command_long_encode(sysid, 200, 400, 0, *[_f(rng) for _ in range(7)])
    else:
        choice = rng.randrange(3)
        if choice == 0:
            msg = mav.odometry_encode(t, 1, 12, _f(rng), _f(rng), _f(rng), [_f(rng) for _ in range(4)],
                                      _f(rng), _f(rng), _f(rng), _f(rng), _f(rng), _f(rng),
                                      [NAN] * 21, [NAN] * 21)
        elif choice == 1:
            msg = mav.hil_sensor_encode(t, *[_f(rng) for _ in range(13)], rng.randrange(2**31))
        else:
            msg = mav.hil_gps_encode(t, 3, rng.randrange(-2**31, 2**31), rng.randrange(-2**31, 2**31),
                                     rng.randrange(-2**31, 2**31), 65535, 65535, 65535, 0, 0, 0, 65535, 10)
    return bytes(msg.pack(mav))


def _ground_frame(rng: random.Random, sysid: int) -> bytes:
    """A valid ground frame that must not change the paper flight (NaN/Inf, wrong target...)."""
    mav = _codec(rng.choice((255, 254, 1, 0, sysid)), rng.choice((190, 0, 1, 250)), rng)
    # another vehicle's system id: 1..255, never ours and never 0 (broadcast would address us)
    other = 1 + (sysid + rng.randrange(1, 250)) % 255
    choice = rng.randrange(7)
    if choice == 0:  # NaN/Inf params to us, commands that must then be refused or be harmless
        cmd = rng.choice((400, 176, 511, 512, 520, 178, 300, 246, 65000))
        msg = mav.command_long_encode(sysid, 1, cmd, rng.randrange(256), *[_f(rng) for _ in range(7)])
    elif choice == 1:  # a forced disarm addressed to another vehicle
        msg = mav.command_long_encode(other, 1, 400, 0, 0.0, 21196.0, 0, 0, 0, 0, 0)
    elif choice == 2:
        name = rng.choice((b"POS_C1", b"POS_ALPHA", b"CTRL_PRESET", b"FS_GCS_ACTION", b"NO_SUCH_PARAM"))
        msg = mav.param_set_encode(sysid, 1, name, rng.choice(BAD_FLOATS), 9)
    elif choice == 3:  # a valid gain change, addressed to another vehicle
        msg = mav.param_set_encode(other, 1, b"POS_C1", 50.0, 9)
    elif choice == 4:
        msg = mav.command_int_encode(sysid, 1, 6, rng.choice((400, 192, 176, 65001)), 0, 0,
                                     *[_f(rng) for _ in range(4)], rng.randrange(-2**31, 2**31),
                                     rng.randrange(-2**31, 2**31), _f(rng))
    elif choice == 5:
        msg = mav.mission_item_int_encode(sysid, 1, rng.randrange(65536), rng.randrange(256), 16, 0, 1,
                                          *[_f(rng) for _ in range(4)], rng.randrange(-2**31, 2**31),
                                          rng.randrange(-2**31, 2**31), _f(rng), 0)
    else:
        msg = mav.param_request_read_encode(sysid, 1, b"\xff" * 16, rng.randrange(-32768, 32768))
    return bytes(msg.pack(mav))


def _malformed(rng: random.Random, frame: bytes) -> bytes:
    """One malformed datagram derived from ``frame`` (or random): holds no intact frame."""
    c = rng.randrange(6)
    if c == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randint(1, 300)))
    if c == 1:  # truncated
        return frame[: rng.randint(1, len(frame) - 1)]
    if c == 2:  # CRC-corrupted: one bit in payload or checksum
        b = bytearray(frame)
        pos = rng.randrange(10, len(b))
        b[pos] ^= 1 << rng.randrange(8)
        return bytes(b)
    if c == 3:  # wrong length byte
        b = bytearray(frame)
        b[1] = (b[1] + rng.randint(1, 255)) % 256
        return bytes(b)
    if c == 4:  # garbage, then a truncated frame
        return bytes(rng.randrange(256) for _ in range(rng.randint(1, 20))) + frame[:-1]
    return bytes([0xFD, 0xFF]) + frame[2:]  # header claims a 255-byte payload that is not there


REPLAYS = ("sim_stale_actuators", "ap_replayed_odometry", "ap_nan_odometry")


def _replay_frame(rng: random.Random, sysid: int, kind: str) -> bytes:
    """A right-sysid HIL frame sent from the fuzzer's (foreign) address."""
    mav = _codec(sysid, AUTOPILOT_COMPONENT_ID if kind == "sim_stale_actuators" else SIM_COMPONENT_ID, rng)
    t = rng.randrange(0, 50) * 4000  # an old, already-flown step of the first 0.2 s
    if kind == "sim_stale_actuators":
        msg = mav.hil_actuator_controls_encode(t, [_f(rng) for _ in range(16)], 128, 1)
    elif kind == "ap_replayed_odometry":  # a plausible, finite, old state (hover at the start)
        msg = mav.odometry_encode(t, 1, 12, 0.0, 3.0, -1.0, [0.7071, 0.0, 0.0, 0.7071], 0.0, 0.0, 0.0,
                                  0.0, 0.0, 0.0, [NAN] * 21, [NAN] * 21)
    else:
        msg = mav.odometry_encode(t, 1, 12, NAN, INF, -INF, [NAN, 0.0, 0.0, 0.0], NAN, NAN, NAN,
                                  NAN, NAN, NAN, [NAN] * 21, [NAN] * 21)
    return bytes(msg.pack(mav))


def build_hostile(sysid: int, n_total: int, seed: int = 0, replay: str | None = None,
                  replay_fraction: float = 0.1) -> dict[str, Hostile]:
    """``n_total`` hostile datagrams split over the three targets (see module docstring).

    ``replay`` (one of :data:`REPLAYS`) turns ``replay_fraction`` of that kind's target
    traffic into right-sysid frames from the fuzzer's address.
    """
    if replay is not None and replay not in REPLAYS:
        raise ValueError(f"replay must be one of {REPLAYS}")
    rng = random.Random(seed)
    out = {t: Hostile(t) for t in TARGETS}
    per = n_total // len(TARGETS)
    replay_target = None if replay is None else ("sim" if replay.startswith("sim") else "ap_hil")
    for target in TARGETS:
        h = out[target]
        n = per + (n_total - per * len(TARGETS) if target == "ground" else 0)
        for _ in range(n):
            r = rng.random()
            if target == "ground":
                frame = _ground_frame(rng, sysid)
                if r < 0.6:
                    h.add("malformed", _malformed(rng, frame))
                else:
                    h.add("valid", frame)
                continue
            own_compid = AUTOPILOT_COMPONENT_ID if target == "sim" else SIM_COMPONENT_ID
            if r < 0.6:
                h.add("malformed", _malformed(rng, _hil_frame(rng, sysid, own_compid, target)))
            elif target == replay_target and r >= 1.0 - replay_fraction:
                h.add("replay", _replay_frame(rng, sysid, replay or ""))
            else:
                foreign = rng.choice([s for s in (0, 1, 255, sysid + 1, sysid - 1) if s != sysid])
                h.add("foreign", _hil_frame(rng, foreign, rng.randrange(256), target))
    return out


# --------------------------------------------------------------- socket stats
def udp_socket_stats(port: int) -> tuple[int, int] | None:
    """(rx_queue bytes, kernel drops) of the 127.0.0.1 UDP socket bound to ``port`` (Linux)."""
    want = f"0100007F:{port:04X}"
    try:
        with open("/proc/net/udp") as fh:
            for line in fh.readlines()[1:]:
                parts = line.split()
                if parts[1] == want:
                    return int(parts[4].split(":")[1], 16), int(parts[-1])
    except OSError:
        return None
    return None


@dataclass(slots=True)
class SendReport:
    sent: dict[str, int] = field(default_factory=dict)
    drops: dict[str, int] = field(default_factory=dict)     # kernel drops while fuzzing (None: socket gone)
    kinds_sent: dict[str, dict[str, int]] = field(default_factory=dict)
    wall_s: float = 0.0
    complete: bool = False


def send_hostile(hostile: dict[str, Hostile], ports: dict[str, int], burst: int = 32,
                 max_queue_bytes: int = 96 * 1024, deadline_s: float = 60.0) -> SendReport:
    """Round-robin bursts to each target, waiting while a target's receive queue is full."""
    rep = SendReport()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # replies (ACKs, PARAM_VALUE) are not read
    drops0 = {t: (udp_socket_stats(ports[t]) or (0, 0))[1] for t in TARGETS}
    idx = dict.fromkeys(TARGETS, 0)
    rep.sent = dict.fromkeys(TARGETS, 0)
    t0 = time.monotonic()
    try:
        while any(idx[t] < len(hostile[t].datagrams) for t in TARGETS):
            if time.monotonic() - t0 > deadline_s:
                break
            progressed = False
            for t in TARGETS:
                h, i = hostile[t], idx[t]
                if i >= len(h.datagrams):
                    continue
                st = udp_socket_stats(ports[t])
                if st is None:  # receiver gone (flight over)
                    idx[t] = len(h.datagrams)
                    continue
                if st[0] > max_queue_bytes:
                    continue
                for data in h.datagrams[i:i + burst]:
                    try:
                        sock.sendto(data, ("127.0.0.1", ports[t]))
                    except OSError:
                        pass
                idx[t] = min(len(h.datagrams), i + burst)
                rep.sent[t] = idx[t]
                progressed = True
            if not progressed:
                time.sleep(0.0005)
        # final drops, read while the sockets still exist
        for t in TARGETS:
            st = udp_socket_stats(ports[t])
            rep.drops[t] = (st[1] - drops0[t]) if st is not None else -1
    finally:
        sock.close()
    rep.kinds_sent = {t: _kinds(hostile[t], rep.sent[t]) for t in TARGETS}
    rep.wall_s = time.monotonic() - t0
    rep.complete = all(rep.sent[t] == len(hostile[t].datagrams) for t in TARGETS)
    return rep


def _kinds(h: Hostile, n: int) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in h.kinds[:n]:
        out[k] = out.get(k, 0) + 1
    return out


# --------------------------------------------------------------------- flight
def _wait_for(procs: Procs, name: str, pattern: re.Pattern[str], timeout_s: float) -> re.Match[str]:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        m = pattern.search(procs.log(name))
        if m:
            return m
        time.sleep(0.02)
    raise AssertionError(f"{name}: no line matching {pattern.pattern!r} within {timeout_s}s")


def _wait_both(ap: Any, sim: Any, timeout_s: float, grace_s: float = 5.0) -> None:
    """Both must exit 0; once one has exited the other gets ``grace_s`` (a disarmed autopilot
    never finishes its reference, a sim whose autopilot died waits forever in lockstep)."""
    end = time.monotonic() + timeout_s
    first_exit = None
    while time.monotonic() < end:
        rcs = (ap.poll(), sim.poll())
        if None not in rcs:
            break
        if first_exit is None and any(rc is not None for rc in rcs):
            first_exit = time.monotonic()
        if first_exit is not None and time.monotonic() - first_exit > grace_s:
            break
        time.sleep(0.05)
    assert ap.poll() == 0, f"autopilot did not exit cleanly (rc {ap.poll()})"
    assert sim.poll() == 0, f"sim did not exit cleanly (rc {sim.poll()})"


def injected_actuators(sysid: int, n: int = 10) -> list[bytes]:
    """Right-sysid HIL_ACTUATOR_CONTROLS for t = 0 with absurd finite controls (3.4e38 m/s^2):
    sent before the autopilot starts, they are *current*, not stale, for the waiting sim."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=AUTOPILOT_COMPONENT_ID)
    return [bytes(mav.hil_actuator_controls_encode(0, [3.4e38, -3.4e38, 3.4e38, 0.0] + [0.0] * 12,
                                                   ACTUATOR_ARMED_FLAG, ACTUATOR_LOCKSTEP_FLAG)
                  .pack(mav)) for _ in range(n)]


def fly(procs: Procs, instance: int, tag: str, hostile: dict[str, Hostile] | None = None,
        timeout_s: float = 120.0, early: list[bytes] | None = None, settle_s: float = 0.0,
        max_speed: float | None = None) -> dict[str, Any]:
    """One lockstep H.3 flight (optionally fuzzed). Returns summary, sim counters and send report.

    ``early`` datagrams go to the sim before the autopilot starts; ``settle_s`` (wall) delays the
    fuzzer after "simulator link up" so that replayed time stamps of the first 0.2 s are old;
    ``max_speed``: the sim's ``--max-speed`` (the same flight, at least 50 s / max_speed of wall,
    so a fuzzer paced by the ground port's budget gets everything in on a fast machine too).
    """
    pace = [] if max_speed is None else ["--max-speed", str(max_speed)]
    sim = procs.start(f"sitl-{tag}", ["-m", "sitl", "--instance", str(instance), "--initial-pos", "3,0,1",
                                      "--gust", "paper", "--duration-s", "50.004", *pace])
    summary_path = procs.workdir / f"summary-{tag}.json"
    if hostile is not None or early:  # the fuzzer must know every port: start the sim alone first
        _wait_for(procs, f"sitl-{tag}", re.compile("listening on UDP"), 20)
    if early:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for data in early:
                s.sendto(data, ("127.0.0.1", hil_port(instance)))
        time.sleep(0.5)  # the sim takes them first (a connect()ed socket: the kernel drops them)
    ap = procs.start(f"autopilot-{tag}", ["-m", "autopilot", "--instance", str(instance), "--paper", "h3",
                                          "--exit-when-done", "--no-zenoh", "--summary", str(summary_path)])
    rep = None
    t0 = time.monotonic()
    if hostile is not None:
        m = _wait_for(procs, f"autopilot-{tag}", AP_LINE, 30)
        if settle_s > 0:
            _wait_for(procs, f"autopilot-{tag}", re.compile("simulator link up"), 30)
            time.sleep(settle_s)
        ports = {"sim": hil_port(instance), "ap_hil": int(m.group(1)), "ground": int(m.group(2))}
        box: dict[str, SendReport] = {}
        th = threading.Thread(target=lambda: box.setdefault("r", send_hostile(hostile, ports)), daemon=True)
        th.start()
        th.join(timeout_s)
        rep = box.get("r")
    _wait_both(ap, sim, timeout_s)
    wall_s = time.monotonic() - t0
    sm = SIM_LINE.search(procs.log(f"sitl-{tag}"))
    assert sm is not None, "sim printed no counters"
    sim_c: dict[str, float] = dict(zip(("t_s", "frames", "resends", "rx", "rejected", "foreign", "stale"),
                                       (float(sm.group(1)), *(int(g) for g in sm.groups()[1:])), strict=True))
    sim_c["peer_changes"] = procs.log(f"sitl-{tag}").count("autopilot restarted")
    return {"summary": json.loads(summary_path.read_text()), "sim": sim_c, "send": rep, "wall_s": wall_s,
            "logs": {n: procs.log(n) for n in (f"sitl-{tag}", f"autopilot-{tag}")}}


def own_stale(run: dict[str, Any]) -> int:
    """Stale actuator answers the sim's own resends explain: a frame the sim resent (its 0.1 s
    timer, on a loaded machine) gets the autopilot's answer twice, the second one stale."""
    return max(0, int(run["sim"]["stale"]) - int(run["sim"]["resends"]))


def account(clean: dict[str, Any], fuzzed: dict[str, Any]) -> dict[str, dict[str, int]]:
    """Hostile datagrams received vs. what the receivers counted, per target."""
    rep: SendReport = fuzzed["send"]
    s0, s1 = clean["summary"], fuzzed["summary"]

    def delta(link: str, key: str) -> int:
        return int(s1[link][key]) - int(s0[link][key])

    out: dict[str, dict[str, int]] = {}
    for t in TARGETS:
        # the HIL sockets are connect()ed to their peer: the kernel drops every other sender's
        # datagrams before the socket (design §5.1), so none is received there
        received = 0 if t in CONNECTED else rep.sent[t] - max(0, rep.drops.get(t, 0))
        if t == "sim":
            counted = {"rejected": fuzzed["sim"]["rejected"] - clean["sim"]["rejected"],
                       "foreign": fuzzed["sim"]["foreign"] - clean["sim"]["foreign"],
                       "stale": own_stale(fuzzed) - own_stale(clean)}
        elif t == "ap_hil":
            counted = {"rejected": delta("hil_link", "rx_rejected"), "foreign": delta("hil_link", "rx_foreign")}
        else:
            counted = {"rejected": delta("ground_link", "rx_rejected"),
                       "accepted": delta("ground_link", "rx_messages")}
        out[t] = {"sent": rep.sent[t], "kernel_drops": rep.drops.get(t, 0), "received": received,
                  **{f"sent_{k}": v for k, v in rep.kinds_sent[t].items()}, **counted,
                  "counted": sum(counted.values())}
    return out


def traceback_free(logs: dict[str, str]) -> bool:
    return not any("Traceback" in text for text in logs.values())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--datagrams", type=int, default=100_000, help="hostile datagrams in total (3 targets)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--replay", choices=REPLAYS, default=None,
                   help="also send right-sysid frames of this kind from the fuzzer's (foreign) address")
    p.add_argument("--instance", type=int, default=None)
    a = p.parse_args(argv)
    inst = a.instance if a.instance is not None else free_instances(1)[0]
    settle_s = 0.3 if a.replay else 0.0
    t_build = time.monotonic()
    hostile = build_hostile(inst + 1, a.datagrams, a.seed, a.replay)
    build_s = time.monotonic() - t_build
    with processes() as procs:
        clean = fly(procs, inst, "clean")
        procs.stop_all()
        fuzzed = fly(procs, inst, "fuzz", hostile, settle_s=settle_s)
    s0, s1 = clean["summary"], fuzzed["summary"]
    figures = {
        "instance": inst, "datagrams": a.datagrams, "replay": a.replay, "build_s": round(build_s, 2),
        "send_wall_s": round(fuzzed["send"].wall_s, 2), "send_complete": fuzzed["send"].complete,
        "clean": {"iae_m_s": s0["iae_m_s"], "max_tilt_deg": s0["max_tilt_deg"], "flight_steps": s0["flight_steps"],
                  "wall_s": round(clean["wall_s"], 2)},
        "fuzzed": {"iae_m_s": s1["iae_m_s"], "max_tilt_deg": s1["max_tilt_deg"],
                   "flight_steps": s1["flight_steps"], "wall_s": round(fuzzed["wall_s"], 2),
                   "controller_faults": s1["controller_faults"], "sim_restarts": s1.get("sim_restarts")},
        "sim_clean": clean["sim"], "sim_fuzzed": fuzzed["sim"],
        "iae_rel_diff": abs(s1["iae_m_s"] - s0["iae_m_s"]) / s0["iae_m_s"],
        "traceback_free": traceback_free(fuzzed["logs"]),
        "accounting": account(clean, fuzzed),
    }
    print(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
