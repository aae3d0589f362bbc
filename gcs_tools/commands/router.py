"""``marscoax-router``: a Python Zenoh session in router mode, standing in for zenohd (design §5).

    marscoax-router [--listen tcp/0.0.0.0:7447 ...] [--zenoh-config FILE]

zenohd is not on PyPI or Debian; a session opened with ``mode: "router"`` routes between the
clients and peers linked to it, which is what a fleet across hosts needs: every process then
runs with ``--zenoh-mode client --zenoh-connect tcp/ROUTER_HOST:7447``. Prints its endpoints
and its Zenoh id, then runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from autopilot.io.zenoh_config import ROUTER_DEFAULT_ENDPOINT, config_dict, to_zenoh_config


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="marscoax-router", description=__doc__.split("\n")[0])
    p.add_argument("--listen", action="append", default=None, metavar="EP",
                   help=f"endpoint to listen on (repeatable; default {ROUTER_DEFAULT_ENDPOINT})")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="another router to link to (repeatable)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="JSON5 base config")
    p.add_argument("--multicast", action="store_true", help="enable multicast scouting")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import zenoh

    listen = args.listen or [ROUTER_DEFAULT_ENDPOINT]
    conf = to_zenoh_config(config_dict("router", listen=listen, connect=args.connect,
                                       multicast=args.multicast), args.zenoh_config)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    with zenoh.open(conf) as session:
        print(f"marscoax-router: zid {session.zid()} listening on {' '.join(listen)}", flush=True)
        while not stop.wait(1.0):
            pass
        print(f"marscoax-router: stopping ({len(session.info.peers_zid())} peers, "
              f"{len(session.info.routers_zid())} routers linked)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
