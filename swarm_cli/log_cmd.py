"""`swarm log`: inspect, plot, export and recover MCAP flight logs."""

from __future__ import annotations

import argparse
import os
import sys

from ground_station.flightlog import export_tlog, format_info, format_texts, info, plot, recover, texts


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="log_command", required=True, metavar="ACTION")
    sub.add_parser("info", help="vehicles, duration, message counts, min separation, collisions, result") \
        .add_argument("file")
    sub.add_parser("texts", help="every STATUSTEXT, log line and planner/mission/link event, with sim and wall "
                                 "times, one a line").add_argument("file")
    for name, help_text, out in (("plot", "PNG of trajectories, altitude and setpoint vs velocity", "png"),
                                 ("export-tlog", "a tlog that pymavlink, MAVProxy and MAVExplorer read", "tlog"),
                                 ("recover", "rewrite a truncated file keeping every complete chunk", "mcap")):
        q = sub.add_parser(name, help=help_text)
        q.add_argument("file")
        q.add_argument("out", nargs="?", default=None, help=f"output .{out} (default: next to FILE)")


def _out(args: argparse.Namespace, suffix: str) -> str:
    if args.out:
        return args.out
    stem = args.file[:-5] if args.file.endswith(".mcap") else args.file
    return stem + suffix


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except BrokenPipeError:     # `swarm log texts FILE | head`: the reader left; that is not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _run(args: argparse.Namespace) -> int:
    if args.log_command == "info":
        print(format_info(info(args.file)))
    elif args.log_command == "texts":
        print(format_texts(texts(args.file)))
    elif args.log_command == "plot":
        print(f"wrote {plot(args.file, _out(args, '.png'))}")
    elif args.log_command == "export-tlog":
        out = _out(args, ".tlog")
        print(f"wrote {export_tlog(args.file, out)} frames to {out}")
    else:
        print(recover(args.file, _out(args, ".recovered.mcap")))
    return 0
