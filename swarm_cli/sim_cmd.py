"""`swarm sim`: serve N simulated vehicles over MAVLink (see sitl_runner.server)."""

from __future__ import annotations

import argparse
import json
import signal
import time
from pathlib import Path

from autopilot.mavlink.endpoint import load_signing_key
from autopilot.mavlink.links import (
    MAX_UDP_PEERS,
    RX_LINK_BYTES,
    RX_LINK_S,
    TCP_IDLE_S,
    TCP_MAX_CLIENTS,
    UDP_PEER_TIMEOUT_S,
)
from sitl.world import MAX_VEHICLES
from sitl_runner.server import PACES, PORT_STRIDE, LoopStats, SimConfig, SwarmServer
from sitl_runner.startup import CompileReporter, print_line
from swarm_cli.errors import UserError
from swarm_cli.live_view import add_foxglove_argument, live_view


def _udp_target(text: str) -> tuple[str, int]:
    parts = text.split(":")
    if len(parts) != 3 or parts[0] != "udp" or not parts[2].isdigit():
        raise argparse.ArgumentTypeError(f"--out must look like udp:HOST:PORT, got {text!r}")
    return parts[1], int(parts[2])


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of `swarm sim`."""
    p.epilog = (f"Peers: each vehicle sends its telemetry to its UDP push targets (--udp-base, --out), to up to "
                f"{MAX_UDP_PEERS} other UDP senders while they keep sending (one silent for {UDP_PEER_TIMEOUT_S:g} s "
                f"is dropped), and to its TCP clients. Each link reads at most a quarter of a physics tick (at most "
                f"{RX_LINK_S * 1e3:g} ms) and {RX_LINK_BYTES // 1024} KB per tick, so a flooding peer slows only its "
                "own link (docs/architecture.md, 'Links and peers'). "
                f"Vehicle k (0-based, up to {MAX_VEHICLES} vehicles) has sysid SYSID_BASE + k, pushes UDP to UDP_BASE "
                f"+ {PORT_STRIDE} k and serves TCP on TCP_BASE + {PORT_STRIDE} k: with the defaults "
                f"vehicle 0 is sysid 1, udp 14550, tcp 5760 and vehicle {MAX_VEHICLES - 1} is sysid {MAX_VEHICLES}, "
                f"udp {14550 + PORT_STRIDE * (MAX_VEHICLES - 1)}, tcp {5760 + PORT_STRIDE * (MAX_VEHICLES - 1)}.")
    p.add_argument("--vehicles", type=int, default=1, help=f"number of vehicles (1-{MAX_VEHICLES})")
    p.add_argument("--scenario", default="empty", help="scenario name (empty, room, obstacle_course) or YAML file")
    p.add_argument("--frame", default="crazyflie2x", help="vehicle model name (crazyflie2x, quad_x500) or YAML file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speedup", type=float, default=1.0, help="sim seconds per wall second; 0 = as fast as possible")
    p.add_argument("--out", type=_udp_target, action="append", default=[], metavar="udp:HOST:PORT",
                   help="extra UDP push target for every vehicle (repeatable)")
    p.add_argument("--sysid-base", type=int, default=1, help="sysid of the first vehicle")
    p.add_argument("--params", default=None, metavar="FILE", help=".parm file applied to every vehicle")
    p.add_argument("--param-dir", default="params", help="where parameters persist per vehicle ('' = nowhere)")
    p.add_argument("--bind", default="127.0.0.1", help="address to bind sockets to (default loopback only)")
    p.add_argument("--udp-base", type=int, default=14550,
                   help="UDP push port of vehicle 0 (+10 per vehicle); 0 = push only to --out targets")
    p.add_argument("--tcp-base", type=int, default=5760,
                   help="TCP server port of vehicle 0 (+10 per vehicle); 0 = a free port for each vehicle")
    p.add_argument("--ports-file", default=None, metavar="FILE",
                   help="write the bound ports as JSON to FILE once every socket is bound (see also the "
                        "'swarm sim: ready {...}' line on stdout)")
    p.add_argument("--pace", default="wall", choices=PACES,
                   help="wall: run at --speedup; client: start paused, sim time advances only on the control "
                        "socket's run_for (implies --control)")
    p.add_argument("--control", action="store_true",
                   help="open a control socket on 127.0.0.1 (a free port, in the ports file): pause, resume, "
                        "run_for, status, stop as JSON lines")
    p.add_argument("--tcp-max-clients", type=int, default=TCP_MAX_CLIENTS, metavar="N",
                   help=f"TCP clients served at once per vehicle; at the cap a new one replaces one that sent no "
                        f"MAVLink for {TCP_IDLE_S:g} s, else it is closed at once (default {TCP_MAX_CLIENTS}: 128 "
                        "vehicles with a client each stay well under the usual limit of 1024 open files)")
    p.add_argument("--signing-key", default=None, metavar="FILE", help="MAVLink 2 signing key file")
    p.add_argument("--sensors", default=None, choices=["ideal", "realistic"], help="override the scenario's preset")
    p.add_argument("--duration", type=float, default=None, help="stop after this many sim seconds")
    add_foxglove_argument(p, "every vehicle's true pose and location, the scenario's obstacles and STATUSTEXTs")


def run(args: argparse.Namespace) -> int:
    """Validate, start the server, print the vehicle table and the ready line (every socket is bound by then),
    run until stopped, save and close."""
    if not 1 <= args.vehicles <= MAX_VEHICLES:
        raise UserError(f"--vehicles must be 1..{MAX_VEHICLES}, got {args.vehicles}")
    if not 1 <= args.sysid_base <= 255 - args.vehicles + 1:
        raise UserError(f"--sysid-base {args.sysid_base} leaves no room for {args.vehicles} vehicles (max sysid 255)")
    if args.speedup < 0:
        raise UserError(f"--speedup must be >= 0, got {args.speedup}")
    if args.tcp_max_clients < 1:
        raise UserError(f"--tcp-max-clients must be >= 1, got {args.tcp_max_clients}")
    for name in ("udp_base", "tcp_base"):
        port = getattr(args, name)
        if not 0 <= port <= 65535 - PORT_STRIDE * (args.vehicles - 1):
            raise UserError(f"--{name.replace('_', '-')} {port} leaves no room for {args.vehicles} vehicles "
                            f"(ports 0..65535, +{PORT_STRIDE} per vehicle)")
    key = load_signing_key(args.signing_key) if args.signing_key else None
    cfg = SimConfig(vehicles=args.vehicles, scenario=args.scenario, model=args.frame, seed=args.seed,
                    speedup=args.speedup, outs=args.out, sysid_base=args.sysid_base, params_file=args.params,
                    param_dir=args.param_dir or None, bind=args.bind, udp_base=args.udp_base, tcp_base=args.tcp_base,
                    signing_key=key, sensor_preset=args.sensors, tcp_max_clients=args.tcp_max_clients,
                    pace=args.pace, control=args.control or args.pace == "client")
    ports_file = Path(args.ports_file) if args.ports_file else None
    t0 = time.monotonic()
    # numba compiles (a cold cache: the first run after an install or an edit) are said as they happen, so that
    # whoever waits for this sim sees it is alive (swarm_cli.processes); `make` warms the cache beforehand
    with CompileReporter(print_line) as compiles, live_view(args.foxglove, host=args.bind, max_rate_hz=None) as view:
        # the view first (a taken port fails before the world loads); the sim bounds its rate (sitl_runner.live_feed)
        server = SwarmServer(cfg)
        compiles.report_done()
        try:
            if view is not None:
                server.attach_live_view(view)
            for sig in (signal.SIGINT, signal.SIGTERM):       # before "ready": a client may stop us at once
                signal.signal(sig, lambda *_: server.stop())
            print(f"swarm sim: {cfg.vehicles} x {cfg.model} in '{cfg.scenario}', seed {cfg.seed}, "
                  f"speedup {cfg.speedup}" + (", pace client (paused until run_for)" if cfg.pace == "client" else ""))
            print(server.vehicle_table())
            if ports_file is not None:
                server.write_ports_file(ports_file)
            print(f"swarm sim: ready {json.dumps(server.ports_report(), separators=(',', ':'))}", flush=True)
            t_ready = time.monotonic()
            stats = server.run(args.duration, install_signals=False)
            t_end = time.monotonic()
        finally:
            server.close()
            if ports_file is not None:
                ports_file.unlink(missing_ok=True)     # a stale file must not pass for a running sim
    print(run_report(stats, t_end - t_ready, t_ready - t0), flush=True)
    return 0


def run_report(stats: LoopStats, wall_s: float, start_s: float | None = None) -> str:
    """The last line of `swarm sim`: sim time over the wall time since it was ready (paused time included: a
    `--pace client` sim waits for its client most of the time), the speed while it stepped, deadline misses."""
    line = (f"swarm sim: stopped after {stats.sim_s:.1f} sim s in {wall_s:.1f} wall s "
            f"({stats.sim_s / wall_s if wall_s > 0 else 0.0:.2f}x), deadline misses {stats.deadline_misses}/"
            f"{stats.ticks}")
    if stats.paused_wall_s >= 0.05:
        line += (f"; paused {stats.paused_wall_s:.1f} wall s, {stats.achieved_speedup:.2f}x while running "
                 f"({stats.wall_s:.1f} wall s)")
    if start_s is not None:
        line += f"; start-up {start_s:.1f} s"
    return line
