"""Where the ground tools find missions: a path, or a bundled mission's name (design §5.4).

A FILE argument that exists is used as given. Otherwise a bare name (``circle``,
``takeoff_spiral_cruise_land.plan``) is looked up in ``$MARSCOAX_MISSIONS`` (a folder, if set)
and then in the missions bundled with the package (``gcs_tools/missions``, package data read
through ``importlib.resources``), trying ``.plan`` then ``.waypoints`` when no suffix is given.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from gcs_tools.client.connection import GcsError

ENV = "MARSCOAX_MISSIONS"
SUFFIXES = (".plan", ".waypoints")


def mission_dirs() -> list[Path]:
    """The folders searched for a mission name, in order."""
    dirs = []
    if os.environ.get(ENV):
        dirs.append(Path(os.environ[ENV]))
    dirs.append(Path(str(resources.files("gcs_tools.missions"))))
    return dirs


def resolve_mission(name: str | Path) -> Path:
    """The mission file for ``name`` (an existing path, or a bundled/``$MARSCOAX_MISSIONS`` name)."""
    p = Path(name)
    if p.is_file():
        return p
    names = [p.name] if p.suffix in SUFFIXES else [p.name + s for s in SUFFIXES]
    for d in mission_dirs():
        for n in names:
            if (d / n).is_file():
                return d / n
    searched = ", ".join(str(d) for d in mission_dirs())
    raise GcsError(f"mission {str(name)!r}: no such file, and no {' or '.join(names)} in {searched} "
                   f"(set {ENV}=DIR to add a folder)")
