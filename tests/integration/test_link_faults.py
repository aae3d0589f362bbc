"""Real-time flights through the fault proxy, and processes killed with SIGKILL mid-flight.

Link faults: the sim runs ``--realtime --speed 1 --duration-s 20 --hil-port P``; the fault proxy
(tests/integration/fault_proxy.py) listens on 4560+N and forwards to P; the autopilot talks to
4560+N as usual and flies the first 20 s of H.3. All profiles fly at the same time (one pair of
processes each) to keep the test short; the autopilot's summary is written on SIGTERM. Each
profile must stay stable (tilt bounded, no controller fault, finite IAE); the IAE change vs.
the clean real-time flight is printed and recorded in docs/reliability.md.

Kills: SIGKILL of the sim -> the autopilot's "simulator silent" failsafe line within its
--hil-timeout-s and a clean SIGTERM exit; SIGKILL of the autopilot -> the lockstep sim reports
"autopilot silent" within --autopilot-timeout-s; the real-time sim cuts thrust after
--hold-last-command-s.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import threading
import time
from pathlib import Path

import pytest

from marscoax_base.wire import hil_port
from tests.integration.fault_proxy import FaultProfile, FaultProxy
from tests.integration.harness import free_instances, processes, wait_exit, wait_line

pytestmark = [pytest.mark.slow, pytest.mark.exclusive]  # wall-clock timing: runs alone (tests/conftest.py)

FLIGHT_S = 20.0
PROFILES: dict[str, FaultProfile] = {
    "clean": FaultProfile(),
    "loss5": FaultProfile(loss_pct=5.0, seed=1),
    "loss20": FaultProfile(loss_pct=20.0, seed=2),
    "dup10": FaultProfile(dup_pct=10.0, seed=3),
    "reorder5": FaultProfile(reorder_pct=5.0, reorder_delay_ms=10.0, seed=4),
    "latency20": FaultProfile(latency_ms=20.0, seed=5),
}
# reordered ODOMETRY reads as a simulator restart (time went backwards): the autopilot disarms
KNOWN_BROKEN: dict[str, str] = {}  # fixed: a frame older than the last step is stale, not a restart


def _free_udp_ports(n: int) -> list[int]:
    """``n`` distinct free UDP ports: the sockets stay bound until all are taken, so the OS cannot
    hand the same port out twice (one at a time it did: two sims of one run got the same HIL
    port, one exited with "Address already in use", CI of c710a5c)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@pytest.fixture(scope="module")
def faulty_flights() -> dict[str, dict]:
    """Fly every profile concurrently; return each autopilot summary plus proxy counters."""
    insts = free_instances(len(PROFILES))
    out: dict[str, dict] = {}
    proxies: dict[str, FaultProxy] = {}
    free_ports = _free_udp_ports(2 * len(PROFILES))
    with processes() as procs:
        try:
            aps = {}
            for (name, prof), inst in zip(PROFILES.items(), insts, strict=True):
                port, from_port = free_ports.pop(), free_ports.pop()
                proxies[name] = FaultProxy(("127.0.0.1", hil_port(inst)), ("127.0.0.1", port), prof,
                                           upstream_bind=("127.0.0.1", from_port)).start()
                procs.start(f"sitl-{name}", ["-m", "sitl", "--instance", str(inst), "--hil-port", str(port),
                                             "--autopilot", f"127.0.0.1:{from_port}",
                                             "--initial-pos", "3,0,1", "--gust", "paper", "--realtime",
                                             "--speed", "1", "--duration-s", str(FLIGHT_S)])
                aps[name] = procs.start(f"autopilot-{name}", [
                    "-m", "autopilot", "--instance", str(inst), "--paper", "h3", "--no-zenoh",
                    "--summary", str(procs.workdir / f"{name}.json")])
            for name in PROFILES:
                wait_line(procs, f"sitl-{name}", "stopped at t=", FLIGHT_S + 30)
            for name, ap in aps.items():
                os.killpg(ap.pid, signal.SIGTERM)
                assert wait_exit(ap, 10) == 0, name
                out[name] = json.loads((procs.workdir / f"{name}.json").read_text())
                out[name]["proxy"] = proxies[name].stats()
                out[name]["traceback"] = "Traceback" in procs.log(f"autopilot-{name}") + procs.log(f"sitl-{name}")
        finally:
            for px in proxies.values():
                px.close()
    clean = out["clean"]["iae_m_s"]
    for name, s in out.items():
        print(f"link faults {name}: iae {s['iae_m_s']:.4f} m*s ({(s['iae_m_s'] / clean - 1) * 100:+.1f} % vs clean) "
              f"max tilt {s['max_tilt_deg']:.1f} deg steps {s['flight_steps']} faults {s['controller_faults']} "
              f"restarts {s['sim_restarts']} proxy {s['proxy']}")
    return out


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_BROKEN[n])) if n in KNOWN_BROKEN else n
    for n in PROFILES])
def test_realtime_flight_through_faulty_link_stays_stable(faulty_flights: dict[str, dict], name: str) -> None:
    s = faulty_flights[name]
    assert not s["traceback"]
    prof = PROFILES[name]
    if prof.loss_pct or prof.dup_pct or prof.reorder_pct:  # the proxy really injected the faults
        st = s["proxy"]["down"]
        assert st["dropped"] + st["duplicated"] + st["reordered"] > 0.5 * st["received"] * (
            prof.loss_pct + prof.dup_pct + prof.reorder_pct) / 100.0
    assert s["sim_restarts"] == 0, "the autopilot mistook the faulty link for a sim restart"
    assert s["armed"], "disarmed during the flight"
    assert s["controller_faults"] == 0
    assert s["max_tilt_deg"] < 80.0
    assert math.isfinite(s["iae_m_s"])
    # the first 20 s: about 5000 control steps, minus lost ODOMETRY frames
    assert s["flight_steps"] >= 0.6 * FLIGHT_S * 250


def test_sim_killed_autopilot_reports_silence_and_still_stops(tmp_path: Path) -> None:
    (inst,) = free_instances(1)
    timeout_s = 1.0
    with processes(tmp_path) as procs:
        sim = procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1", "--gust",
                                   "paper", "--realtime", "--speed", "1"])
        ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3", "--no-zenoh",
                                       "--hil-timeout-s", str(timeout_s), "--summary", str(tmp_path / "s.json")])
        wait_line(procs, "autopilot", "simulator link up", 20)
        time.sleep(2.0)
        os.killpg(sim.pid, signal.SIGKILL)
        delay = wait_line(procs, "autopilot", "simulator silent", timeout_s + 3.0)
        print(f"sim SIGKILL -> 'simulator silent' after {delay:.2f} s (--hil-timeout-s {timeout_s})")
        assert delay <= timeout_s + 0.5
        assert ap.poll() is None, "the autopilot exited on its own"
        os.killpg(ap.pid, signal.SIGTERM)
        assert wait_exit(ap, 5) == 0
        summary = json.loads((tmp_path / "s.json").read_text())
        assert summary["hil_losses"] >= 1
        assert "Traceback" not in procs.log("autopilot")


def test_autopilot_killed_lockstep_sim_reports_silence(tmp_path: Path) -> None:
    (inst,) = free_instances(1)
    timeout_s = 1.0
    with processes(tmp_path) as procs:
        sim = procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1", "--gust",
                                   "paper", "--autopilot-timeout-s", str(timeout_s)])
        ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3", "--no-zenoh"])
        wait_line(procs, "sitl", "autopilot connected", 20)
        time.sleep(0.3)  # a lockstep H.3 takes ~2-5 s of wall time here: this is mid-flight
        os.killpg(ap.pid, signal.SIGKILL)
        delay = wait_line(procs, "sitl", "autopilot silent", timeout_s + 3.0)
        print(f"autopilot SIGKILL -> 'autopilot silent' after {delay:.2f} s (--autopilot-timeout-s {timeout_s})")
        assert delay <= timeout_s + 0.5
        os.killpg(sim.pid, signal.SIGTERM)
        assert wait_exit(sim, 5) == 0
        stopped = procs.log("sitl").split("stopped at t=")[1]
        assert float(stopped.split("s")[0]) < 50.0, "the kill came after the flight"
        assert "Traceback" not in procs.log("sitl")


def test_autopilot_killed_realtime_sim_cuts_thrust(tmp_path: Path) -> None:
    (inst,) = free_instances(1)
    hold_s = 0.5
    with processes(tmp_path) as procs:
        sim = procs.start("sitl", ["-m", "sitl", "--instance", str(inst), "--initial-pos", "3,0,1", "--gust",
                                   "paper", "--realtime", "--speed", "1", "--hold-last-command-s", str(hold_s)])
        ap = procs.start("autopilot", ["-m", "autopilot", "--instance", str(inst), "--paper", "h3", "--no-zenoh"])
        wait_line(procs, "sitl", "autopilot connected", 20)
        time.sleep(2.0)
        os.killpg(ap.pid, signal.SIGKILL)
        delay = wait_line(procs, "sitl", "thrust cut", hold_s + 3.0)
        print(f"autopilot SIGKILL -> 'thrust cut' after {delay:.2f} s (--hold-last-command-s {hold_s}, speed 1)")
        assert delay <= hold_s + 0.5
        os.killpg(sim.pid, signal.SIGTERM)
        assert wait_exit(sim, 5) == 0
        assert "Traceback" not in procs.log("sitl")


def _through_proxy(profile: FaultProfile, n: int = 400) -> tuple[list[int], dict]:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.3)
    got: list[int] = []

    def drain() -> None:  # read while sending: the loopback receive buffer holds ~250 datagrams
        try:
            while True:
                got.append(int.from_bytes(sink.recv(16), "big"))
        except TimeoutError:
            pass

    with FaultProxy(("127.0.0.1", 0), sink.getsockname(), profile) as px:
        reader = threading.Thread(target=drain)
        reader.start()
        src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i in range(n):
            src.sendto(i.to_bytes(4, "big"), px.listen_addr)
            time.sleep(0.0002)  # let the proxy see them one by one, as at 250 Hz
        reader.join()
        src.close()
        stats = px.stats()
    sink.close()
    return got, stats


def test_fault_proxy_injects_seeded_faults() -> None:
    lossy = FaultProfile(loss_pct=20.0, dup_pct=10.0, seed=7)
    got, st = _through_proxy(lossy)
    up = st["up"]
    assert up["received"] == 400 and 40 < up["dropped"] < 120 and 15 < up["duplicated"] < 70
    assert len(got) == up["sent"] == 400 - up["dropped"] + up["duplicated"]
    assert _through_proxy(lossy)[0] == got, "same seed, same faults"
    assert _through_proxy(FaultProfile(loss_pct=20.0, dup_pct=10.0, seed=8))[0] != got
    shuffled, st2 = _through_proxy(FaultProfile(reorder_pct=10.0, reorder_delay_ms=5.0, seed=1))
    assert sorted(shuffled) == list(range(400)) and shuffled != sorted(shuffled)
    assert st2["up"]["reordered"] > 10
    t0 = time.monotonic()
    late, _ = _through_proxy(FaultProfile(latency_ms=50.0), n=1)
    assert late == [0] and time.monotonic() - t0 >= 0.05
