"""`swarm fly MISSION.yaml`: run a scripted multi-vehicle mission over MAVLink, logged to MCAP."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ground_station.mission_file import load_mission_file
from ground_station.mission_runner import MissionRunner
from ground_station.station import GroundStation
from swarm_cli.errors import UserError
from swarm_cli.live_view import add_foxglove_argument, live_view
from swarm_cli.processes import PORTS_FILE_WAIT_S, StartError, wait_for_ports_file

EXIT_SUCCESS, EXIT_MISSION_FAILED = 0, 1
EXIT_LOG_INCOMPLETE = 3            # the mission succeeded, the flight log stopped early
EXIT_FAILED_LOG_INCOMPLETE = 4     # the mission failed and the flight log stopped early
EXIT_DEGRADED = 5                  # every step done, but a run_policy step missed its safety margins
EXIT_STATUS = f"""exit status:
  {EXIT_SUCCESS}  the mission succeeded and its flight log is complete
  {EXIT_MISSION_FAILED}  the mission failed (the summary names each failed vehicle and why)
  2  the mission file or an option was refused, or a vehicle's link could not be opened
  {EXIT_LOG_INCOMPLETE}  the mission succeeded but the flight log is incomplete (e.g. the disk filled up: logging
     stopped with one warning, the flight and its summary went on); `swarm log recover LOG` keeps its
     complete chunks
  {EXIT_FAILED_LOG_INCOMPLETE}  the mission failed and the flight log is incomplete
  {EXIT_DEGRADED}  every step was done, but a run_policy step was DEGRADED: its goals were reached with a contact, a
     closest approach under the policy's minimum, or more than 1 % of stale holds or late ticks (the summary
     says which)
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.epilog = EXIT_STATUS
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.add_argument("mission", help="mission YAML file (see missions/)")
    p.add_argument("--log", default=None, help="MCAP output (default logs/<mission>-<time>.mcap)")
    p.add_argument("--force", action="store_true",
                   help="overwrite the log file even if it is not a flight log this tool wrote")
    p.add_argument("--udp-base", type=int, default=None, help="override the mission's UDP base port")
    p.add_argument("--ports-file", default=None, metavar="FILE",
                   help="reach the mission's vehicles over TCP at the ports a `swarm sim --ports-file FILE` "
                        "bound (overrides the mission's urls and --udp-base)")
    p.add_argument("--ports-wait", type=float, default=PORTS_FILE_WAIT_S, metavar="S",
                   help="wait up to S wall seconds for the ports file to appear, or for a stale one (its sim is no "
                        f"longer running) to be replaced (default {PORTS_FILE_WAIT_S:g}; 0 = do not wait)")
    add_foxglove_argument(p, "the ground station's view (poses, fixes, STATUSTEXTs, the planner's setpoints)")


def default_log_path(name: str) -> Path:
    return Path("logs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"


def urls_from_ports_file(path: str | Path, sysids: list[int], wait_s: float = PORTS_FILE_WAIT_S) -> dict[int, str]:
    """{sysid: tcp URL} for `sysids` from a `swarm sim --ports-file` JSON file; UserError names what is wrong.
    A sim started just before writes the file once its sockets are bound (seconds; minutes when it compiles its
    kernels on a cold cache), so a missing file, or a stale one (its sim is no longer running: it was killed), is
    waited for up to `wait_s`, saying so (swarm_cli.processes.wait_for_ports_file)."""
    path = Path(path)
    try:
        report = wait_for_ports_file(path, wait_s, progress=lambda text: print(f"swarm fly: {text}", flush=True))
        listed = {int(v["sysid"]): (str(v["host"]), int(v["tcp"])) for v in report["vehicles"]}
    except StartError as exc:
        raise UserError(str(exc)) from None
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"{path}: not a swarm sim ports file: {exc!r}") from None
    missing = [s for s in sysids if s not in listed]
    if missing:
        raise UserError(f"{path}: no vehicle with sysid {missing[0]} (the sim has {sorted(listed)})")
    return {s: f"tcp:{'127.0.0.1' if listed[s][0] == '0.0.0.0' else listed[s][0]}:{listed[s][1]}" for s in sysids}


def scenario_obstacles(name: str) -> list[dict]:
    """A scenario's obstacles as scene dicts, for mission files (the ground station reads no scenario itself);
    ConfigError (a ValueError) names the file and the reason."""
    from sitl.scenario import load_scenario
    return [o.as_dict() for o in load_scenario(name).obstacles]


def run(args: argparse.Namespace) -> int:
    mission = load_mission_file(args.mission, scenario_obstacles)   # refused here, before anything is sent
    if args.ports_file is not None:
        mission.urls = urls_from_ports_file(args.ports_file, list(mission.urls), args.ports_wait)
    elif args.udp_base is not None:
        mission.urls = {sysid: f"udpin:127.0.0.1:{args.udp_base + 10 * i}" for i, sysid in enumerate(mission.urls)}
    log_path = Path(args.log or mission.log or default_log_path(mission.name))
    check_log_path(log_path, args.force)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"mission_file": str(Path(args.mission).resolve()), "mission": mission.name,
            "vehicles": ",".join(map(str, mission.urls)), "scenario": mission.scenario or ""}
    with live_view(args.foxglove) as view, GroundStation(mission.urls, log_path, meta, live=view,
                                                         open_log_on_first_frame=True) as gs:
        if mission.scenario:
            gs.add_scene(mission.obstacles)
        result = MissionRunner(gs, mission).run()
    result.log_incomplete = gs.log_incomplete          # closing the log may have failed too
    print(result.summary())
    if gs.writer is not None:
        print(f"log: {log_path}" + (" (incomplete)" if result.log_incomplete else ""))
    else:
        print(f"log: none written ({log_path}: no vehicle ever answered)")
    return exit_status(result.success, bool(result.log_incomplete), bool(result.degraded))


MCAP_MAGIC = b"\x89MCAP0\r\n"
OUR_LIBRARY = b"swarm-sitl flightlog"


def check_log_path(path: Path, force: bool) -> None:
    """Refuse (UserError) to overwrite a file that is not a flight log this tool wrote, unless `force`: a
    mission's `log:` field must not be able to replace any file the user can write."""
    if path.is_dir():
        raise UserError(f"{path}: the log path is a directory")
    if not path.exists() or force:
        return
    try:
        with open(path, "rb") as f:
            head = f.read(256)
    except OSError as exc:
        raise UserError(f"{path}: cannot read the existing file: {exc.strerror or exc}") from None
    if not (head.startswith(MCAP_MAGIC) and OUR_LIBRARY in head):
        raise UserError(f"{path}: exists and is not a flight log written by swarm; refusing to overwrite it "
                        "(choose another --log, or pass --force)")


def exit_status(success: bool, log_incomplete: bool, degraded: bool = False) -> int:
    """The exit status of `swarm fly` (EXIT_STATUS)."""
    if log_incomplete:
        return EXIT_LOG_INCOMPLETE if success and not degraded else EXIT_FAILED_LOG_INCOMPLETE
    if success and degraded:
        return EXIT_DEGRADED
    return EXIT_SUCCESS if success else EXIT_MISSION_FAILED
