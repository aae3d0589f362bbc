"""Parameter contract (docs/parameters.md): the protocol (list paced, read by name/index, set with
refusals, bytewise INT32, 16-char names, read-only), the registry's subscribers, the bindings
onto each config, and that every declared parameter reaches a consumer."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from autopilot.control import controller as ctl
from autopilot.control.controller import ControllerConfig
from autopilot.guidance import navigator as nav
from autopilot.param_registry import ParamRegistry, ParamSpec
from autopilot.services import commander as cmd
from autopilot.services.commander import CommanderConfig
from autopilot.services.params import INT32, REAL32, ParamProtocol
from autopilot.services.supervisor import VEHICLE_PARAMS, vehicle_registry

DOCS = Path(__file__).resolve().parents[2] / "docs" / "parameters.md"


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def as_int(raw: float) -> int:
    return struct.unpack("<i", struct.pack("<f", raw))[0]


def int_bytes_as_float(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


class Link:
    def __init__(self, registry: ParamRegistry | None = None) -> None:
        self.gcs = mavlink.MAVLink(None, 255, 190)
        self.gcs_rx = mavlink.MAVLink(None, 255, 190)
        self.veh = mavlink.MAVLink(None, 1, 1)
        self.veh_rx = mavlink.MAVLink(None, 1, 1)
        self.changes: list[tuple[str, float]] = []
        self.reg = reg = registry or vehicle_registry()
        reg.subscribe(reg.names(), lambda names: self.changes.extend((n, reg.get(n)) for n in sorted(names)))
        self.store = ParamProtocol(self.veh, reg)

    def send(self, msg, now_s: float = 0.0):
        (rx,) = self.veh_rx.parse_buffer(msg.pack(self.gcs))
        return [self.back(m) for m in self.store.handle(rx, now_s)]

    def back(self, m):
        (out,) = self.gcs_rx.parse_buffer(m.pack(self.veh))
        return out

    def set(self, name: str, value: float, ptype: int = REAL32, now_s: float = 0.0):
        return self.send(self.gcs.param_set_encode(1, 1, name.encode(), value, ptype), now_s)

    def read(self, name: str = "", index: int = -1):
        return self.send(self.gcs.param_request_read_encode(1, 1, name.encode(), index))


def types(msgs) -> list[str]:
    return [m.get_type() for m in msgs]


@pytest.fixture
def link() -> Link:
    return Link()


def test_names_fit_and_are_unique():
    names = [s.name for s in VEHICLE_PARAMS]
    assert len(set(names)) == len(names)
    assert all(1 <= len(n) <= 16 and n == n.upper() for n in names)
    assert (REAL32, INT32) == (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32)


def test_list_is_paced_and_complete(link):
    n = len(link.store)
    first = link.send(link.gcs.param_request_list_encode(1, 1), now_s=0.0)
    assert 1 <= len(first) <= 8  # one burst, not the whole table
    got = list(first)
    t = 0.0
    while link.store.listing:
        t += 0.001
        got += [link.back(m) for m in link.store.tick(t)]
    # 200 messages/s: the list takes about n / 200 s, not one instant.
    assert t == pytest.approx((n - 1) / 200.0, abs=0.01)
    assert [m.param_index for m in got] == list(range(n))
    assert {m.param_count for m in got} == {n}
    assert [m.param_id for m in got] == link.reg.names()
    assert link.store.tick(t + 1.0) == []


def test_list_request_restarts(link):
    link.send(link.gcs.param_request_list_encode(1, 1), now_s=0.0)
    link.store.tick(0.02)
    again = link.send(link.gcs.param_request_list_encode(1, 1), now_s=0.03)
    assert again[0].param_index == 0


def test_read_by_name_and_index(link):
    (m,) = link.read("POS_C3")
    assert (m.param_id, m.param_value, m.param_type) == ("POS_C3", 2.0, REAL32)
    i = link.reg.names().index("POS_C3")
    assert m.param_index == i
    (by_index,) = link.read("IGNORED_NAME", i)
    assert by_index.param_id == "POS_C3"


def test_read_unknown_gives_statustext_and_param_error(link):
    out = link.read("NO_SUCH_PARAM")
    assert types(out) == ["STATUSTEXT", "PARAM_ERROR"]
    assert out[1].error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert "NO_SUCH_PARAM" in out[0].text
    out = link.read(index=len(link.store))
    assert "PARAM_VALUE" not in types(out)


def test_set_accepted_echoes_and_calls_back(link):
    out = link.set("POS_C1", 0.7)
    assert types(out) == ["PARAM_VALUE"]
    assert out[0].param_id == "POS_C1" and out[0].param_value == f32(0.7)
    assert link.changes == [("POS_C1", f32(0.7))]
    assert link.set("POS_C1", 0.7)[0].param_value == f32(0.7)
    assert len(link.changes) == 1  # same value again: echoed, no change reported


@pytest.mark.parametrize("name, value", [("POS_GAMMA", 1.5), ("POS_C1", -0.1), ("POS_C1", math.nan),
                                         ("POS_C1", math.inf), ("MAX_TILT_DEG", 90.0),
                                         ("MIS_TAKEOFF_ALT", 60.0)])  # > MIS_MAX_ALT = 50
def test_bad_values_refused_with_current_value(link, name, value):
    before = link.reg.get(name)
    out = link.set(name, value)
    assert types(out) == ["STATUSTEXT", "PARAM_ERROR", "PARAM_VALUE"]
    assert out[1].error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    assert out[2].param_id == name and out[2].param_value == f32(before)
    assert link.reg.get(name) == before
    assert link.changes == []


def test_set_unknown_name(link):
    out = link.set("NOT_A_PARAM", 1.0)
    assert types(out) == ["STATUSTEXT", "PARAM_ERROR"]
    assert link.changes == []


def test_read_only_refused_but_owner_sets_it(link):
    out = link.set("CTRL_RATE_HZ", int_bytes_as_float(500), INT32)
    assert types(out) == ["STATUSTEXT", "PARAM_ERROR", "PARAM_VALUE"]
    assert out[1].error == mavlink.MAV_PARAM_ERROR_READ_ONLY and "read-only" in out[0].text
    assert as_int(out[2].param_value) == 250 and link.changes == []
    assert link.reg.set("CTRL_RATE_HZ", 500, owner=True) == (None, ["CTRL_RATE_HZ"])
    assert as_int(link.read("CTRL_RATE_HZ")[0].param_value) == 500


def test_int32_params_are_bytewise(link):
    (m,) = link.read("CTRL_RATE_HZ")
    assert m.param_type == INT32 and as_int(m.param_value) == 250
    out = link.set("OBS_KIND", int_bytes_as_float(1), INT32)  # MAVSDK / spec encoding
    assert types(out) == ["PARAM_VALUE"] and as_int(out[0].param_value) == 1
    out = link.set("OBS_KIND", 2.0, REAL32)  # MAVProxy on a generic autopilot: plain float
    assert as_int(out[0].param_value) == 2
    out = link.set("OBS_KIND", 1.5, REAL32)
    assert types(out)[:2] == ["STATUSTEXT", "PARAM_ERROR"] and as_int(out[-1].param_value) == 2
    out = link.set("OBS_KIND", int_bytes_as_float(7), INT32)
    assert as_int(out[-1].param_value) == 2
    assert link.changes == [("OBS_KIND", 1.0), ("OBS_KIND", 2.0)]


def test_sixteen_char_names_round_trip():
    long16 = ParamSpec("ABCDEFGHIJKLMNOP", 1.0, 0.0, 2.0, "-", "sixteen")
    link = Link(ParamRegistry((long16,)))
    (m,) = link.read("ABCDEFGHIJKLMNOP")
    assert m.param_id == "ABCDEFGHIJKLMNOP"
    assert link.set("ABCDEFGHIJKLMNOP", 1.5)[0].param_value == 1.5
    with pytest.raises(ValueError):
        ParamRegistry((ParamSpec("ABCDEFGHIJKLMNOPQ", 0, 0, 1, "-", "17"),))


def test_other_targets_ignored(link):
    assert link.send(link.gcs.param_request_read_encode(2, 1, b"POS_C1", -1)) == []
    assert link.send(link.gcs.param_set_encode(1, 5, b"POS_C1", 0.9, REAL32)) == []
    assert link.reg.get("POS_C1") == 0.5


def test_untouched_store_leaves_config_bit_identical(link):
    base = ControllerConfig()
    assert ctl.BINDING.apply(base, link.reg) == base
    assert ctl.BINDING.apply(base, link.reg).c_psi1 == 0.5  # not float32(0.5)...
    assert ctl.BINDING.apply(base, link.reg).k_s_psi == 0.1  # ...nor float32(0.1)
    tuned = ControllerConfig.preset("tuned")
    assert ctl.BINDING.apply(tuned, vehicle_registry(tuned, "tuned")) == tuned


def test_changed_gains_reach_the_controller_config(link):
    for name, value, ptype in (("POS_C1", 0.7, REAL32), ("POS_L41", 3125.0, REAL32), ("ALT_LZ6", 4.0, REAL32),
                               ("YAW_GAMMA", 0.2, REAL32), ("OBS_KIND", int_bytes_as_float(1), INT32),
                               ("TAU_OPT", int_bytes_as_float(2), INT32), ("OBS_SUBSTEPS", 4.0, REAL32)):
        assert types(link.set(name, value, ptype)) == ["PARAM_VALUE"], name
    cfg = ctl.BINDING.apply(ControllerConfig(), link.reg)
    assert cfg.c1 == f32(0.7)
    assert cfg.pos_l_lin == (25.0, 250.0, 1250.0, 3125.0, 3125.0)
    assert cfg.alt_l_frac == (1.5, 2.5, 4.0)
    assert cfg.gamma_psi == f32(0.2)
    assert cfg.observer_kind == "leso" and cfg.tau_derivs == "extension"
    assert cfg.observer_substeps == 4 and isinstance(cfg.observer_substeps, int)
    assert cfg.c2 == 1.0  # untouched


def test_preset_loads_its_gains(link):
    tuned = ControllerConfig.preset("tuned")
    out = link.set("CTRL_PRESET", int_bytes_as_float(2), INT32)
    names = [m.param_id for m in out]
    assert names[0] == "CTRL_PRESET" and "POS_L11" in names and "POS_L12" in names
    cfg = ctl.BINDING.apply(ControllerConfig(), link.reg)
    for a, b in zip(cfg.pos_l_lin + cfg.pos_l_frac + cfg.alt_l_lin,
                    tuned.pos_l_lin + tuned.pos_l_frac + tuned.alt_l_lin, strict=True):
        assert a == pytest.approx(b, rel=1e-6)


def test_commander_limits_follow_params(link):
    link.set("MIS_MAX_ALT", 20.0)
    link.set("MIS_TAKEOFF_ALT", 3.0)
    cfg = cmd.BINDING.apply(CommanderConfig(), link.reg)
    assert (cfg.max_alt_m, cfg.default_takeoff_alt_m, cfg.max_speed_mps) == (20.0, 3.0, 5.0)


def test_navigator_config_follows_params(link):
    link.set("MIS_SPEED", 2.0)
    link.set("RTL_ALT", 8.0)
    cfg = nav.BINDING.apply(nav.NavigatorConfig(), link.reg)
    # MIS_ACC_RAD untouched: the exact default, not its float32
    assert (cfg.cruise_speed_mps, cfg.rtl_altitude_m, cfg.acceptance_radius_m) == (2.0, 8.0, 0.3)
    assert cfg.max_horizontal_speed_mps == 5.0


def test_docs_table_is_generated_and_current():
    """docs/parameters.md's table is what ``python -m autopilot.services.param_docs`` writes."""
    from autopilot.services import param_docs

    text = DOCS.read_text()
    assert param_docs.render(text) == text, "stale: run python -m autopilot.services.param_docs"
    assert param_docs.main(["--check"]) == 0
    assert param_docs.render(text.replace("| `MIS_SPEED` | REAL32 | 1 |", "| `MIS_SPEED` | REAL32 | 2 |")) == text


def test_param_cli_get_set_list(capsys):
    from autopilot.services.vehicle_status import SensorHealth, VehicleStatus
    from gcs_tools.cli import main
    from tests.contract.test_commander import FakeVehicle

    with FakeVehicle(VehicleStatus(sensors=SensorHealth.all_healthy())) as veh:
        url = f"udpout:127.0.0.1:{veh.port}"
        assert main(["param", "get", "pos_c2", "--connect", url]) == 0
        assert capsys.readouterr().out.strip() == "POS_C2 = 1"
        assert main(["param", "set", "POS_C2", "1.25", "--connect", url]) == 0
        assert veh.params.registry.get("POS_C2") == 1.25
        assert main(["param", "set", "OBS_KIND", "2", "--connect", url]) == 0
        assert veh.params.registry.get("OBS_KIND") == 2.0
        capsys.readouterr()
        assert main(["param", "set", "POS_GAMMA", "3", "--connect", url]) == 1
        assert "not in [0.01, 0.99]" in capsys.readouterr().err
        assert main(["param", "get", "NOPE", "--connect", url]) == 1
        assert "unknown" in capsys.readouterr().err
        assert main(["param", "list", "--connect", url]) == 0
        lines = capsys.readouterr().out.strip().splitlines()
        assert len(lines) == len(veh.params)
        assert "OBS_KIND         2" in lines and "POS_C2           1.25" in lines
