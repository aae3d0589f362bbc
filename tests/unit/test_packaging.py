"""The shell around the stack: console scripts, compose file, CLI help and errors."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from marscoax_base.wire import hil_port

ROOT = Path(__file__).resolve().parents[2]


def _scripts() -> dict[str, str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def _compose() -> dict:
    yaml = pytest.importorskip("yaml")
    return yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())


def test_every_console_script_target_imports():
    import importlib

    for name, target in _scripts().items():
        module, _, func = target.partition(":")
        assert callable(getattr(importlib.import_module(module), func)), name


def test_compose_services_run_real_console_scripts():
    compose = _compose()
    services = compose["services"]
    assert {"sim", "autopilot", "router", "logger", "mavproxy"} <= set(services)
    known = set(_scripts()) | {"mavproxy.py"}
    for name, svc in services.items():
        cmd = svc["command"]
        assert cmd[0] in known, f"service {name} runs {cmd[0]!r}, not a console script"
    assert "flightlogs" in compose["volumes"]
    assert any(v.startswith("flightlogs:") for v in services["logger"]["volumes"])


def test_compose_commands_parse_with_the_real_argument_parsers():
    """Each service's arguments are accepted by that script's own parser (no typo survives)."""
    from autopilot.__main__ import build_parser as ap_parser
    from sitl.__main__ import build_parser as sim_parser

    services = _compose()["services"]
    sim_parser().parse_args(services["sim"]["command"][1:])
    ap_parser().parse_args(services["autopilot"]["command"][1:])


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=60, cwd=ROOT)


def test_help_lists_every_subcommand_with_one_line():
    from gcs_tools.cli import COMMANDS

    out = _run("gcs_tools.cli", "--help")
    assert out.returncode == 0
    for name, (_mod, help_text) in COMMANDS.items():
        assert name in out.stdout
        assert "\n" not in help_text and len(help_text) < 100


@pytest.mark.parametrize("sub", ["demo", "reproduce", "mission", "arm", "start", "fly", "param", "monitor", "log",
                                 "takeoff", "hold", "rtl", "land"])
def test_each_subcommand_help(sub):
    out = _run("gcs_tools.cli", sub, "--help")
    assert out.returncode == 0, out.stderr
    assert "usage: marscoax " + sub in out.stdout


def test_wrong_argument_exits_2_with_message():
    out = _run("gcs_tools.cli", "--no-such-flag")
    assert out.returncode == 2
    assert "error" in out.stderr
    out = _run("sitl", "--instance", "notanumber")
    assert out.returncode == 2 and "invalid int value" in out.stderr


def test_bind_failure_names_the_port():
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", hil_port(97)))
    try:
        out = _run("sitl", "--instance", "97")
    finally:
        s.close()
    assert out.returncode != 0
    assert "4657" in out.stderr
