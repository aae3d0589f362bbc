"""Missions flown in process: the autopilot's own code and the SITL's own code, one loop, no clock.

The two-process lockstep flight of a mission (design §5.2) is: the sim holds its first frame while
the vehicle waits on the ground; the ground station uploads the mission, arms and starts it; the
autopilot releases the frame; then frame, answer, step, until the vehicle has landed and waits on
the ground again. This module runs exactly that in one process, with the real objects on both
sides — ``sitl.sim_process.SimProcess`` (World, frame encoder, actuator checks) and
``autopilot.app.Autopilot`` (state source, supervisor, navigator, mission protocol, controller,
hold logic) — handing each side the other's datagram bytes directly instead of through UDP, and
the ground station's messages through :class:`LoopbackGround`, a connection object on which the
very ``MissionClient.upload`` and arm / mission-start commands of ``marscoax demo`` run. So the
IAE equals the two-process flight's bit for bit (tests/integration/test_mission_cosim.py).

``state_source`` flies the mission on the estimate (``"estimate"``) or the truth (None: the
autopilot's default), as ``marscoax demo --state-source`` does: the estimator aligns on the ground
in sim time before the vehicle holds for the ground station (design §10).

Both objects bind a loopback UDP socket each (their constructors do) but no datagram is sent
between them; a run needs no free fixed port.
"""

from __future__ import annotations

import io
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from autopilot.ap_config import AutopilotConfig, StateSourceConfig  # noqa: E402
from autopilot.app import Autopilot  # noqa: E402
from autopilot.records import MissionItem  # noqa: E402
from gcs_tools.client.mission_client import MissionClient  # noqa: E402
from gcs_tools.client.plan_files import load_mission_file  # noqa: E402
from gcs_tools.commands.vehicle_cli import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_MISSION_START, command_long  # noqa: E402
from marscoax_base.mavlink_frames import decode_datagram  # noqa: E402
from marscoax_base.wire import GCS_COMPONENT_ID  # noqa: E402
from sitl.nav_sensors import NavSensorConfig  # noqa: E402
from sitl.sim_config import SimConfig  # noqa: E402
from sitl.sim_process import SimProcess  # noqa: E402

GROUND_ADDR = ("127.0.0.1", 1)  # the in-process ground station's (nominal) address


class _ToAutopilot:
    """The file of the ground codec: every frame written goes straight to the supervisor."""

    def __init__(self, ground: LoopbackGround) -> None:
        self.ground = ground

    def write(self, data: bytes) -> None:
        self.ground.deliver(data)


class LoopbackGround:
    """A ground-station connection (``mav``, ``recv_match``, target ids) wired to an in-process
    Autopilot: sends are handled at once, replies queue up until read."""

    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.target_system = ap.sysid
        self.target_component = 1
        self.mav = mavlink2.MAVLink(_ToAutopilot(self), srcSystem=255, srcComponent=GCS_COMPONENT_ID)
        self._parser = mavlink2.MAVLink(None, srcSystem=255, srcComponent=GCS_COMPONENT_ID)
        self._inbox: deque[Any] = deque()

    def deliver(self, data: bytes) -> None:
        sup = self.ap.sup
        msgs, _raws, _bad = decode_datagram(self.ap.ground.parser, data)
        for msg in msgs:
            sup.handle_ground(msg, time.monotonic(), GROUND_ADDR)
        for out, _dest in sup.drain():
            got, _r, _b = decode_datagram(self._parser, self.ap.ground.pack(out))
            self._inbox.extend(got)

    def recv_match(self, type: Any = None, blocking: bool = False, timeout: float | None = None) -> Any:  # noqa: A002
        types = [type] if isinstance(type, str) else type
        while self._inbox:
            msg = self._inbox.popleft()
            if types is None or msg.get_type() in types:
                return msg
        return None


@dataclass
class MissionCosimResult:
    summary: dict[str, Any]          # the autopilot's own summary (as --summary writes it)
    sim_s: float
    touchdowns: int
    held_frames: int


def fly_mission_inprocess(items: list[MissionItem], *, instance: int = 0, preset: str = "mission",
                          gust: str = "paper", seed: int = 0, max_sim_s: float = 1200.0,
                          state_source: str | None = None, nav: NavSensorConfig | None = None,
                          setup: Callable[[Autopilot], None] | None = None,
                          **autopilot: Any) -> MissionCosimResult:
    """Fly ``items`` as ``marscoax demo`` does (sim defaults: start at rest at home, ``gust``), in process.
    ``nav``: the sim's navigation sensors and terrain (default: the sim's defaults, as the demo);
    ``setup``: called with the autopilot before the flight (research instruments, e.g.
    benchmarks/navigation_gap.py's oracles); ``autopilot``: further AutopilotConfig fields (e.g.
    ``ground_contact``)."""
    ap = Autopilot(AutopilotConfig(instance=instance, preset=preset, zenoh=False, sim_port=9,
                                   state_source=StateSourceConfig(kind=state_source),
                                   hil_bind=("127.0.0.1", 0), ground_bind=("127.0.0.1", 0), gcs_targets=(),
                                   **autopilot),
                   log=io.StringIO())
    sim = SimProcess(SimConfig(instance=instance, gust=gust, seed=seed, bind_port=0,
                               autopilot_port=ap.hil.local_addr[1], **({} if nav is None else {"nav": nav})),
                     log=io.StringIO())
    if setup is not None:
        setup(ap)
    sim_addr, ap_addr = ap.hil.sim_addr, sim.autopilot_addr
    ground = LoopbackGround(ap)
    started = False
    end_us = int(round(max_sim_s * 1e6))
    try:
        while sim.world.t_us < end_us:
            frame = sim.build_frame()
            ap.on_hil_datagram(decode_datagram(ap.hil.parser, frame)[0], sim_addr)
            sim.handle_datagram(ap.last_actuator_raw or b"", ap_addr)
            if not sim.answered():
                if started:
                    break  # landed and waiting on the ground again: the flight is over
                _start(ap, ground, items)
                started = True
                ap.answer_held()  # as the autopilot's loop does once a ground command released it
                sim.handle_datagram(ap.last_actuator_raw or b"", ap_addr)
                if not sim.answered():
                    raise RuntimeError("the vehicle still waits on the ground after arm + mission start")
            sim.advance(sim.lockstep_input())
        else:
            raise RuntimeError(f"mission not over after {max_sim_s:g} s of sim time")
        return MissionCosimResult(ap.summary(), sim.world.t_us / 1e6, ap.sup.touchdowns, ap.held_frames)
    finally:
        ap.hil.close()
        ap.ground.close()
        sim.sock.close()


def _start(ap: Autopilot, ground: LoopbackGround, items: list[MissionItem]) -> None:
    """Upload, arm, start: the sequence of gcs_tools.commands.fly.fly_mission, on the held frame."""
    ap.sup.tick(time.monotonic(), True)  # sensor health from the frame just taken (the app ticks every 5 ms)
    ap.sup.drain()
    MissionClient(ground).upload(items)
    for command, params in ((MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)), (MAV_CMD_MISSION_START, (0.0, 0.0))):
        reply = command_long(ground, command, params)
        if not reply.accepted:
            raise RuntimeError(f"command {command} refused: {reply.name} ({'; '.join(reply.texts)})")


def fly_mission_file(path: str | Path, **kw: Any) -> MissionCosimResult:
    _home, items = load_mission_file(path)
    return fly_mission_inprocess(items, **kw)
