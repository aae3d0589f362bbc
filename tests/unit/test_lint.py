"""Code health: ruff clean everywhere, the architecture's import contracts (import-linter, declared in
pyproject.toml) kept, and mypy clean on the packages those contracts call pure."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _tool(name: str) -> str:
    exe = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if exe is None:
        pytest.skip(f"{name} not installed (pip install -e '.[lint]')")
    return exe


def _pure_modules() -> list[str]:
    """Source modules of the 'pure' contract, as paths (the contract is the one list)."""
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (pure,) = [c for c in conf["contracts"] if c["name"].startswith("Pure packages")]
    paths = []
    for mod in pure["source_modules"]:
        p = ROOT / mod.replace(".", "/")
        paths.append(str(p.relative_to(ROOT)) if p.is_dir() else str(p.relative_to(ROOT)) + ".py")
    return paths


def test_ruff_clean() -> None:
    out = subprocess.run([_tool("ruff"), "check", "."], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_import_contracts_kept() -> None:
    out = subprocess.run([_tool("lint-imports")], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "0 broken" in out.stdout


def test_import_contracts_catch_a_socket_in_the_controller(tmp_path: Path) -> None:
    """The contracts can fail: a copy of the tree whose controller opens a socket is refused."""
    for name in ("pyproject.toml", "marscoax_base", "sitl", "autopilot", "gcs_tools"):
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(src, tmp_path / name)
    with open(tmp_path / "autopilot" / "control" / "feso.py", "a") as f:
        f.write("\nimport socket  # noqa\n")
    out = subprocess.run([_tool("lint-imports")], cwd=tmp_path, capture_output=True, text=True,
                         env={"PYTHONPATH": str(tmp_path), "PATH": ""})
    assert out.returncode != 0
    assert "autopilot.control is not allowed to import socket" in out.stdout


@pytest.mark.slow
def test_mypy_clean_on_pure_modules() -> None:
    out = subprocess.run([_tool("mypy"), *_pure_modules()], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
