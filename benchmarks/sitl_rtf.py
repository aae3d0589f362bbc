"""Real-time factor of the two-process SITL in lockstep, and where a step's time goes.

Runs the 50 s H.3 flight as two real processes (marscoax-sitl + marscoax-autopilot,
lockstep, default rates: plant 1 kHz, control/HIL 250 Hz), then measures in this process with
the same code:

* the whole step of each process, both driven in one process without sockets (the sim's
  ``handle_datagram`` + ``advance`` + ``build_frame``, the autopilot's frame decode +
  ``on_hil_datagram`` + ground service): what is left of the two-process wall time per step is
  the wire and the scheduling (two one-way UDP latencies, wake-ups, cache effects);
* the parts of a step: physics (one control period of RK4 substeps), control
  (FlatnessController.update), MAVLink encode/decode of the per-step messages as the processes
  do them (docs/logging.md §6), and a loopback UDP round trip between two processes.

Prints figures; asserts nothing.

    python benchmarks/sitl_rtf.py [--runs N]
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from autopilot.control.controller import ControllerConfig, FlatnessController, control_step, usable_step  # noqa: E402
from autopilot.guidance.reference import H3Reference  # noqa: E402
from autopilot.mavlink.hil_decode import state_from_odometry  # noqa: E402
from marscoax_base.airframe import AirframeParams  # noqa: E402
from marscoax_base.jit import HotPath  # noqa: E402
from marscoax_base.mavlink_codec import FastMAVLink, ValuesPacker, ValuesUnpacker  # noqa: E402
from marscoax_base.mavlink_frames import decode_datagram  # noqa: E402
from sitl.gusts import SinusoidalGust  # noqa: E402
from sitl.hil_encode import odometry_args, odometry_fields  # noqa: E402
from sitl.plant import hover_state  # noqa: E402
from sitl.simulator import World, finite_period, sample_period_args, sine_period  # noqa: E402


def two_process_flight(instance: int = 42, jit: bool = True) -> dict:
    """The two processes fly H.3 in lockstep; ``jit``: as they do by default (plant and controller
    steps compiled, loaded from the disk cache ``compiled_twins`` fills: docs/design.md §4.1), else
    both with ``--no-jit`` (all Python)."""
    flags = [] if jit else ["--no-jit"]
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "s.json"
        sim = subprocess.Popen([sys.executable, "-m", "sitl", "--instance", str(instance), "--initial-pos",
                                "3,0,1", "--gust", "paper", *flags], stderr=subprocess.DEVNULL, cwd=ROOT)
        try:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "autopilot", "--instance", str(instance), "--paper", "h3",
                            "--exit-when-done", "--no-zenoh", "--summary", str(summary), *flags],
                           stderr=subprocess.DEVNULL, cwd=ROOT, check=True, timeout=300)
            wall_total = time.perf_counter() - t0
        finally:
            sim.terminate()
            sim.wait()
        out = json.loads(summary.read_text())
        out["wall_incl_startup_s"] = wall_total
        return out


def compiled_twins(wait_s: float | None = None) -> tuple[HotPath, HotPath]:
    """The SITL's plant period (the paper's gust) and the autopilot's controller step, compiled as
    the processes build them, waited for (up to ``wait_s`` each); this leaves them in the disk
    cache for the H.3 processes to load."""
    plant = HotPath(sine_period, finite_period)
    ctrl = HotPath(control_step, usable_step)
    plant.start(*sample_period_args(World(hover_state((3.0, 0.0, 1.0)), AirframeParams(), SinusoidalGust())))
    ctrl.start(*FlatnessController(ControllerConfig.preset("paper")).sample_step_args(0.004))
    if not (plant.wait(wait_s) and ctrl.wait(wait_s)):
        raise SystemExit(f"no compiled twins: plant {plant.status}, controller {ctrl.status}")
    return plant, ctrl


def per_step_costs(n: int = 4000, fast: bool = True, twins: tuple[HotPath, HotPath] | None = None
                   ) -> dict[str, float]:
    """One step's parts in process; ``fast``: the codec paths the processes use (ValuesPacker for
    ODOMETRY and HIL_ACTUATOR_CONTROLS, FastMAVLink's decode of ODOMETRY, ValuesUnpacker of the
    answer: docs/logging.md §6), else plain pymavlink messages (what they used before);
    ``twins``: physics and control through these compiled twins (docs/design.md §4.1)."""
    ref = H3Reference()
    world = World(state=hover_state((3.0, 0.0, 1.0)), params=AirframeParams(), gust=SinusoidalGust())
    ctrl = FlatnessController(ControllerConfig.preset("paper"))
    if twins is not None:
        world.period, ctrl.step_fn = twins
    codec = FastMAVLink if fast else mavlink2.MAVLink
    sim_mav = codec(None, 1, 200)
    ap_mav = codec(None, 1, 1)
    if fast:
        pack_odometry = ValuesPacker(sim_mav, mavlink2.MAVLink_odometry_message).pack
        pack_actuator = ValuesPacker(ap_mav, mavlink2.MAVLink_hil_actuator_controls_message).pack
        parse_actuator = ValuesUnpacker(mavlink2.MAVLink_hil_actuator_controls_message)

        def odometry(state: list[float], t_us: int) -> bytes:
            return pack_odometry(*odometry_args(state, t_us))

        def actuator(t_us: int, controls: list[float]) -> bytes:
            return pack_actuator(t_us, controls, 128, 1)
    else:
        def odometry(state: list[float], t_us: int) -> bytes:
            return sim_mav.odometry_encode(**odometry_fields(state, t_us)).pack(sim_mav)

        def actuator(t_us: int, controls: list[float]) -> bytes:
            return ap_mav.hil_actuator_controls_encode(t_us, controls, 128, 1).pack(ap_mav)

        def parse_actuator(data: bytes) -> object:
            return decode_datagram(sim_mav, data)
    raw = odometry(world.state, 0)
    ctrl.reset(state_from_odometry(decode_datagram(ap_mav, raw)[0][0]))
    t_phys = t_ctrl = t_enc = t_dec = 0.0
    u = (3.71, 0.0, 0.0, 0.0)
    pc = time.perf_counter
    for _ in range(n):
        a = pc()
        raw = odometry(world.state, world.t_us)
        b = pc()
        msg = decode_datagram(ap_mav, raw)[0][0]
        vs = state_from_odometry(msg)
        c = pc()
        u = ctrl.update(vs, ref.sample(vs.t_s), 0.004)
        d = pc()
        act = actuator(world.t_us, list(u) + [0.0] * 12)
        e = pc()
        parse_actuator(act)
        f = pc()
        world.step(u, 4000, 1000)
        g = pc()
        t_enc += (b - a) + (e - d)
        t_dec += (c - b) + (f - e)
        t_ctrl += d - c
        t_phys += g - f
    return {"physics_us": t_phys / n * 1e6, "control_us": t_ctrl / n * 1e6,
            "mavlink_encode_us": t_enc / n * 1e6, "mavlink_decode_us": t_dec / n * 1e6}


def process_steps(instance: int = 44, twins: tuple[HotPath, HotPath] | None = None) -> dict[str, float]:
    """The H.3 flight with both processes' step code driven in this process, no sockets: the
    sim's frame goes to the autopilot's decoder and ``on_hil_datagram``, its answer to the sim's
    ``handle_datagram`` and ``advance``; µs per step of each side (wall, this process alone).
    ``twins``: the plant period and the controller step compiled from the first step, else Python."""
    import io

    from autopilot.ap_config import AutopilotConfig
    from autopilot.app import Autopilot
    from sitl.sim_config import SimConfig
    from sitl.sim_process import SimProcess

    quiet = io.StringIO()
    sim = SimProcess(SimConfig(instance=instance, initial_pos_enu_m=(3.0, 0.0, 1.0), gust="paper", jit=False),
                     log=quiet)
    ap = Autopilot(AutopilotConfig(instance=instance, preset="paper", paper="h3", zenoh=False,
                                   exit_when_done=True, jit=False), log=quiet)
    if twins is not None:
        sim.world.period, ap.controller.step_fn = twins
    answers: list[bytes] = []
    ap.hil.send_raw = lambda data, addr=None: answers.append(data)  # type: ignore[method-assign]
    sim._send = lambda data: None  # type: ignore[method-assign]
    sim.peer = ap_addr = sim.autopilot_addr
    sim_addr = ap.hil.sim_addr
    hil = ap.hil
    pc = time.perf_counter
    t_sim = t_ap = 0.0
    steps = 0
    try:
        while not ap.paper_done and steps < 20000:
            a = pc()
            sim._heartbeat()
            frame = sim.build_frame()
            b = pc()
            msgs, _raws, _bad = decode_datagram(hil.parser, frame)  # HilLink.recv's work
            hil.stats.rx_datagrams += 1
            hil.stats.rx_messages += len(msgs)
            hil.stats.last_rx_wall_s = time.monotonic()
            ap.on_hil_datagram(msgs, sim_addr)
            now = time.monotonic()
            if now >= ap._next_ground:
                ap._next_ground = now + 0.005
                ap.service_ground(now)
            c = pc()
            while answers:
                sim.handle_datagram(answers.pop(0), ap_addr)
            sim.advance(sim.lockstep_input())
            d = pc()
            t_sim += (b - a) + (d - c)
            t_ap += c - b
            steps += 1
    finally:
        sim.sock.close()
        ap.hil.close()
        ap.ground.close()
    return {"sim_step_us": t_sim / steps * 1e6, "autopilot_step_us": t_ap / steps * 1e6}


def udp_round_trip_us(n: int = 5000, spin: bool = True) -> float:
    """Loopback UDP ping-pong with a second process; ``spin`` polls without sleeping, as the
    lockstep links do (a sleeping process on an idle vCPU wakes up tens of µs late)."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    a.bind(("127.0.0.1", 0))
    a.setblocking(not spin)
    echo = subprocess.Popen([sys.executable, "-c", (
        "import socket,sys\n"
        "s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM);s.bind(('127.0.0.1',0))\n"
        f"s.setblocking({not spin})\n"
        "print(s.getsockname()[1],flush=True)\n"
        "while True:\n"
        " try:\n  d,a=s.recvfrom(2048)\n except BlockingIOError:\n  continue\n"
        " if d==b'q': break\n s.sendto(d,a)\n")],
        stdout=subprocess.PIPE, text=True)
    port = int(echo.stdout.readline())
    payload = b"x" * 64

    def ping() -> None:
        a.sendto(payload, ("127.0.0.1", port))
        while True:
            try:
                a.recvfrom(2048)
                return
            except BlockingIOError:
                continue

    for _ in range(200):
        ping()
    t0 = time.perf_counter()
    for _ in range(n):
        ping()
    rtt = (time.perf_counter() - t0) / n * 1e6
    a.sendto(b"q", ("127.0.0.1", port))
    echo.wait()
    return rtt


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=3, help="flights of each kind, interleaved (default 3)")
    runs = ap.parse_args().runs
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at start")
    t0 = time.perf_counter()
    twins = compiled_twins()  # also fills the disk cache the flights' processes load them from
    print(f"compiled twins ready in {time.perf_counter() - t0:.2f} s (plant {twins[0].build_s:.2f} s, "
          f"controller {twins[1].build_s:.2f} s; a warm cache loads them)")
    flights: dict[bool, list[dict]] = {False: [], True: []}
    for _ in range(runs):
        for jit in (False, True):
            flights[jit].append(two_process_flight(jit=jit))
    for jit in (False, True):
        f = flights[jit]
        if len({x["iae_m_s"] for x in f} | {flights[not jit][0]["iae_m_s"]}) != 1:
            print("  !! IAE differs between flights:", [x["iae_m_s"] for x in f])
    procs = {jit: process_steps(twins=twins if jit else None) for jit in (False, True)}
    costs = {jit: per_step_costs(twins=twins if jit else None) for jit in (False, True)}
    before = per_step_costs(fast=False)
    rtt = udp_round_trip_us(spin=True)
    rtt_sleep = udp_round_trip_us(spin=False)
    print(f"two-process H.3 flight, lockstep, plant 1000 Hz / control 250 Hz, {runs} of each interleaved")
    med: dict[bool, dict] = {}
    for jit in (False, True):
        f = sorted(flights[jit], key=lambda x: x["rtf"])
        med[jit] = m = f[len(f) // 2]
        alls = ", ".join(f"{x['rtf']:.1f}" for x in flights[jit])
        print(f"  {'compiled steps' if jit else 'Python (--no-jit)':<18} real-time factor median {m['rtf']:.1f}x "
              f"(all: {alls})   wall {m['wall_s']:.3f} s "
              f"(incl. start-up {m['wall_incl_startup_s']:.2f} s)   IAE {m['iae_m_s']!r} m*s"
              )
    print(f"  ratio compiled / Python: {med[True]['rtf'] / med[False]['rtf']:.2f}")
    for jit in (False, True):
        flight, pr, co = med[jit], procs[jit], costs[jit]
        steps = flight["control_steps"]
        step_us = flight["wall_s"] / steps * 1e6
        parts = sum(co.values()) + rtt
        both = pr["sim_step_us"] + pr["autopilot_step_us"]
        print(f"per-step split, {'compiled steps' if jit else 'Python'}: each process's whole step (both driven "
              f"in this process, no sockets)")
        print(f"  {'sim step':<20} {pr['sim_step_us']:7.1f} us   (answer, physics, frame)")
        print(f"  {'autopilot step':<20} {pr['autopilot_step_us']:7.1f} us   (decode, state, control, "
              f"accounting, answer, ground service)")
        print(f"  {'wire + scheduling':<20} {step_us - both:7.1f} us   (the two-process wall per step ({step_us:.1f} "
              f"us, median flight) minus both steps: 2 one-way UDP latencies, wake-ups, cache effects)")
        print("  parts of a step (in-process, the same code):")
        for k, v in co.items():
            extra = f"   (plain pymavlink messages: {before[k]:.1f} us)" if k.startswith("mavlink") else ""
            print(f"    {k:<20} {v:7.1f} us{extra}")
        print(f"    {'udp_round_trip_us':<20} {rtt:7.1f} us   (polling; {rtt_sleep:.1f} us when both sides sleep)")
        print(f"    {'sum of parts':<20} {parts:7.1f} us   (rest = glue in the two steps, loop, dispatch, "
              f"scheduling: {step_us - parts:.1f} us; glue alone: {both - sum(co.values()):.1f} us)")
    floor = 7.5 + 2 * 2.4 + 2 * 7.0
    step_us = med[True]["wall_s"] / med[True]["control_steps"] * 1e6
    print(f"  wire floor (1 RTT + 2 packs + 2 parses, issue's figures) {floor:.1f} us; "
          f"the full step with the compiled steps is {step_us / floor:.1f}x the floor")


if __name__ == "__main__":
    main()
