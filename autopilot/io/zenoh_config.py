"""Zenoh session configuration for the autopilot and the ground tools (design §5).

Topology (peer mode, the default; multicast and gossip scouting off so nothing leaves loopback
unless asked):

* the autopilot of instance ``i`` *listens* on ``tcp/127.0.0.1:7450+i``;
* every tool (logger, monitor, replay, benchmarks) *connects* to the instances it is given
  (``--instance N`` repeated) and listens nowhere, unless ``--zenoh-listen`` says so.

Zenoh 1.x peers do not forward for one another by default, so in the default topology a tool
sees only what the sessions it is linked to publish (e.g. the logger's decoded
``marscoax/<sysid>/mavlink/<MSG>`` keys reach a monitor only if the monitor connects to the
logger, ``--zenoh-listen`` on the logger). For fleets and several hosts run ``marscoax-router``
and give every process ``--zenoh-mode client --zenoh-connect tcp/HOST:7447``.

Two departures from Zenoh's defaults in every session we build (not in a ``--zenoh-config``
file, which is the user's): shared memory is off (``SHARED_MEMORY``: a long-lived receiver kept
every sender's pool mapped), and tools reconnect every 0.1-0.5 s (``TOOL_CONNECT_RETRY``).

``config_dict`` is pure (stdlib only) so the rules are unit-testable; ``zenoh`` is imported only
when a ``zenoh.Config`` is built.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from typing import Any

from marscoax_base.wire import zenoh_port

ROUTER_DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
# Tools follow vehicles that come and go (one autopilot process per flight): Zenoh's default
# reconnect back-off (1 s doubling to 4 s) missed up to 4 s of each new flight. Loopback
# connection attempts are cheap, so retry every 0.1 s growing to 0.5 s.
TOOL_CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}
# Shared memory off: Zenoh 1.x moves payloads > 3 KiB (our frame batches) through a 16 MiB SHM
# pool per sending process, and a receiver keeps every sender's pool mapped for its own lifetime
# (eclipse-zenoh/zenoh#2787). A logger that outlives many autopilots grew ~19 MiB per flown
# autopilot process: 2.4 GiB over the 120-flight soak (issue 7). Loopback TCP is fast enough.
SHARED_MEMORY = False
MODES = ("peer", "client", "router")


def instance_endpoint(instance: int, host: str = "127.0.0.1") -> str:
    """The endpoint the autopilot of ``instance`` listens on in peer mode (7450 + instance)."""
    return f"tcp/{host}:{zenoh_port(instance)}"


def config_dict(mode: str = "peer", listen: Sequence[str] = (), connect: Sequence[str] = (),
                multicast: bool = False, connect_retry: dict[str, float] | None = None) -> dict[str, Any]:
    """Build the JSON5-compatible dict for one session.

    ``listen``/``connect`` are explicit endpoint lists (possibly empty: an empty listen list
    keeps a peer from opening its default listener on every interface); ``connect_retry`` the
    reconnect back-off (Zenoh's ``connect/retry``), None for Zenoh's default.
    """
    if mode not in MODES:
        raise ValueError(f"zenoh mode must be one of {MODES}, not {mode!r}")
    conf: dict[str, Any] = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": multicast}, "gossip": {"enabled": False}},
        "transport": {"shared_memory": {"enabled": SHARED_MEMORY}},
    }
    if connect_retry is not None:
        conf["connect"]["retry"] = dict(connect_retry)
    return conf


def to_zenoh_config(conf: dict[str, Any], base_file: str | None = None) -> Any:
    """Turn ``conf`` into a ``zenoh.Config``; keys of ``conf`` override those of ``base_file``."""
    import zenoh

    if base_file is None:
        return zenoh.Config.from_json5(json.dumps(conf))
    zconf = zenoh.Config.from_file(base_file)
    for key, value in _flatten(conf):
        zconf.insert_json5(key, json.dumps(value))
    return zconf


def _flatten(conf: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    # insert_json5 takes "a/b/c" paths; leaves are endpoint lists, booleans and strings.
    out: list[tuple[str, Any]] = []
    for key, value in conf.items():
        path = f"{prefix}/{key}" if prefix else key
        if isinstance(value, dict):
            out.extend(_flatten(value, path))
        else:
            out.append((path, value))
    return out


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--zenoh-mode``, ``--zenoh-listen``, ``--zenoh-connect`` and ``--zenoh-config``."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=MODES, default=None,
                   help="session mode (default: peer; with --zenoh-config, the file's)")
    g.add_argument("--zenoh-listen", action="append", default=None, metavar="EP",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7450 (repeatable)")
    g.add_argument("--zenoh-connect", action="append", default=None, metavar="EP",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="JSON5 zenoh config file; the flags above override its keys")


def _overrides(args: argparse.Namespace, listen: Sequence[str],
               connect: Sequence[str], connect_retry: dict[str, float] | None = None) -> dict[str, Any]:
    mode = getattr(args, "zenoh_mode", None)
    explicit_listen = getattr(args, "zenoh_listen", None)
    explicit_connect = getattr(args, "zenoh_connect", None)
    if getattr(args, "zenoh_config", None):
        # With a file, only what the user typed overrides it.
        conf: dict[str, Any] = {}
        if mode:
            conf["mode"] = mode
        if explicit_listen is not None:
            conf["listen"] = {"endpoints": explicit_listen}
        if explicit_connect is not None:
            conf["connect"] = {"endpoints": explicit_connect}
        return conf
    mode = mode or "peer"
    if mode == "client" and explicit_connect is None:
        explicit_connect = [ROUTER_DEFAULT_ENDPOINT]
    return config_dict(
        mode,
        listen=explicit_listen if explicit_listen is not None else (listen if mode != "client" else ()),
        connect=explicit_connect if explicit_connect is not None else connect,
        connect_retry=connect_retry,
    )


def config_dict_from_args(args: argparse.Namespace, instance: int) -> dict[str, Any]:
    """Serving side (the autopilot): listen on ``7450+instance`` unless told otherwise."""
    return _overrides(args, listen=[instance_endpoint(instance)], connect=())


def tool_config_dict_from_args(args: argparse.Namespace, instances: Sequence[int]) -> dict[str, Any]:
    """Tool side: connect to every given instance's endpoint, listen nowhere by default."""
    return _overrides(args, listen=(), connect=[instance_endpoint(i) for i in instances],
                      connect_retry=TOOL_CONNECT_RETRY)


def config_from_args(args: argparse.Namespace, instance: int) -> Any:
    """``zenoh.Config`` for the autopilot of ``instance`` (see module docstring)."""
    return to_zenoh_config(config_dict_from_args(args, instance), getattr(args, "zenoh_config", None))


def tool_config_from_args(args: argparse.Namespace, instances: Sequence[int]) -> Any:
    """``zenoh.Config`` for a tool that follows ``instances``."""
    return to_zenoh_config(tool_config_dict_from_args(args, instances),
                           getattr(args, "zenoh_config", None))
