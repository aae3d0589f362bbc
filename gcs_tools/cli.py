"""`marscoax` command line: one dispatcher, one module per sub-command.

Each sub-command module exposes ``configure(parser)`` and ``run(args) -> int`` and
imports its heavy dependencies inside ``run`` so that ``--help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help). Order is the order shown in --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("gcs_tools.commands.demo",
             "Fly the demo mission end to end (sim + autopilot + Zenoh + MCAP) and summarise."),
    "reproduce": ("gcs_tools.commands.reproduce", "Reproduce the paper's experiments (Appendix H) in process."),
    "mission": ("gcs_tools.commands.mission_cli", "Upload, download or clear the vehicle's mission."),
    "arm": ("gcs_tools.commands.vehicle_cli", "Arm (or --disarm) the vehicle."),
    "start": ("gcs_tools.commands.vehicle_cli", "Start the uploaded mission."),
    "takeoff": ("gcs_tools.commands.vehicle_cli", "Take off to ALT metres above home (armed, on the ground)."),
    "hold": ("gcs_tools.commands.vehicle_cli", "Hold position (PX4 AUTO.LOITER)."),
    "rtl": ("gcs_tools.commands.vehicle_cli", "Return to launch and land."),
    "land": ("gcs_tools.commands.vehicle_cli", "Land where the vehicle is."),
    "fly": ("gcs_tools.commands.fly", "Upload a mission, arm, start and follow it until landed and disarmed."),
    "param": ("gcs_tools.commands.param_cli", "Get, set or list the vehicle's MAVLink parameters."),
    "monitor": ("gcs_tools.commands.monitor", "Show live vehicle state from Zenoh, or print raw samples."),
    "log": ("gcs_tools.flightlog.log_tools", "Summarise, plot, replay or recover an MCAP flight log."),
    "campaign": ("gcs_tools.commands.campaign",
                 "Run, report or replay flight campaigns (Monte-Carlo, sweeps) on Dask."),
}


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="marscoax",
        description="marscoax: MAVLink SITL flight stack for a Mars coaxial-rotor UAV.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    wanted = None
    if argv:
        wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)  # every default shown
        p.set_defaults(_module=module_name, _name=name)
        # Only the chosen sub-command's module is imported (keeps --help and startup fast).
        if name == wanted:
            module = importlib.import_module(module_name)
            configure = getattr(module, f"configure_{name}", None) or module.configure
            configure(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    module = importlib.import_module(args._module)
    runner = getattr(module, f"run_{args._name}", None) or module.run
    try:
        return int(runner(args) or 0)
    except KeyboardInterrupt:
        print("marscoax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
