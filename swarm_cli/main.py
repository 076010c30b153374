"""The `swarm` command: subcommands for the simulator, flights, training, logs and the demo."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable, Sequence

from ground_station.flightlog import LogError
from ground_station.link import LinkError
from ground_station.missions import MissionFileError
from ground_station.vehicle import CommandError
from rl_agents.policy import PolicyError
from sitl.validation import ConfigError
from swarm_cli import demo_cmd, eval_cmd, fly_cmd, log_cmd, sim_cmd, train_cmd

COMMANDS: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]] = {
    "sim": ("serve simulated quadrotors as ArduCopter-compatible MAVLink vehicles", sim_cmd.add_arguments,
            sim_cmd.run),
    "fly": ("run a scripted multi-vehicle mission (YAML) over MAVLink, logged to MCAP", fly_cmd.add_arguments,
            fly_cmd.run),
    "log": ("inspect, plot, export or recover an MCAP flight log", log_cmd.add_arguments, log_cmd.run),
    "demo": ("the main job: trained agents fly a SITL swarm over MAVLink, logged to MCAP", demo_cmd.add_arguments,
             demo_cmd.run),
    "train": ("train MAPPO on a task: progress, metrics CSV, learning curve, checkpoints", train_cmd.add_arguments,
              train_cmd.run),
    "eval": ("evaluate a checkpoint on fresh-seed episodes against the scripted baseline", eval_cmd.add_arguments,
             eval_cmd.run),
}
USER_ERRORS = (demo_cmd.DemoError, PolicyError, ValueError, OSError, ConfigError, MissionFileError, LogError,
               LinkError, CommandError, TimeoutError)


class UserError(Exception):
    """A mistake in what the user asked for: printed as one line, exit code 2, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarm", description="MAVLink SITL for quadrotor swarms")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (help_text, add_args, _) in COMMANDS.items():
        add_args(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return COMMANDS[args.command][2](args)
    except (UserError, *USER_ERRORS) as exc:
        print(f"swarm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
