"""Code health the issues demand: ruff clean everywhere, mypy clean on the pure modules, and the
pure modules (math, protocol state machines) never import sockets, Zenoh or MCAP."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PURE = [
    "sitl/params.py", "sitl/plant.py", "sitl/gusts.py", "sitl/ground.py", "sitl/simulator.py",
    "sitl/hil_encode.py", "sitl/sensors.py",
    "autopilot/records.py", "autopilot/geo.py", "autopilot/feso.py", "autopilot/flatness.py",
    "autopilot/backstepping.py", "autopilot/controller.py", "autopilot/reference.py",
    "autopilot/trajectory.py", "autopilot/navigator.py", "autopilot/pid_flat.py", "autopilot/hil_decode.py",
    "autopilot/mission.py", "autopilot/mission_protocol.py", "autopilot/commander.py", "autopilot/params.py",
    "autopilot/telemetry.py", "autopilot/vehicle_status.py", "autopilot/supervisor.py",
    "autopilot/mavlink_frames.py", "autopilot/signing.py",
]
ALLOWED_TOP = {"numpy", "pymavlink", "autopilot", "sitl"}
FORBIDDEN = {"socket", "zenoh", "mcap", "subprocess", "threading", "asyncio", "selectors"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("module", PURE)
def test_pure_modules_import_no_io(module: str) -> None:
    imported = _imports(ROOT / module)
    assert not imported & FORBIDDEN, f"{module} imports {imported & FORBIDDEN}"
    stdlib = set(sys.stdlib_module_names)
    assert imported <= stdlib | ALLOWED_TOP, f"{module} imports {imported - stdlib - ALLOWED_TOP}"


def _tool(name: str) -> str:
    exe = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if exe is None:
        pytest.skip(f"{name} not installed (pip install -e '.[lint]')")
    return exe


def test_ruff_clean() -> None:
    out = subprocess.run([_tool("ruff"), "check", "."], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.slow
def test_mypy_clean_on_pure_modules() -> None:
    out = subprocess.run([_tool("mypy"), *PURE], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
