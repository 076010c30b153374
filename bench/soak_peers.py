"""The peers of the soak benchmark (bench/soak.py), each run in a process of its own:

- `proxy_main`: a lossy UDP relay per vehicle (the ground station's radio): drops a share of the datagrams in
  each direction (seeded), forwards the rest;
- `fuzz_main`: a hostile peer: malformed, truncated, random and valid-but-hostile MAVLink frames over UDP and
  TCP, new UDP source ports and TCP connections coming and going;
- `gcs_main`: a ground station flying a scripted mission (the `swarm fly` path: GroundStation + MissionRunner)
  over the relays, one mission after another, each with its own GroundStation and MCAP log.

Every loop is bounded by a stop event and a wall-clock deadline; every socket is bound before it is reported.
"""

from __future__ import annotations

import logging
import math
import random
import selectors
import socket
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mav

from swarm_testing.fuzz import COMMANDS, HANDLED, SPECIAL, mutate, random_message

HOME_LAT, HOME_LON = 47.397742, 8.545594          # sitl/scenarios/empty.yaml
M_PER_DEG_LAT = 111_320.0


# ---- the lossy relay -------------------------------------------------------------------------------------
class _Relay:
    """One vehicle's relay: `gcs_sock` is what the ground station sends to (udpout), `vehicle_sock` talks to the
    vehicle's own UDP socket (the vehicle answers whoever sends to it)."""

    def __init__(self, vehicle_addr: tuple[str, int]) -> None:
        self.vehicle_addr = vehicle_addr
        self.gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_sock.bind(("127.0.0.1", 0))
        self.vehicle_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_sock.bind(("127.0.0.1", 0))
        for s in (self.gcs_sock, self.vehicle_sock):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setblocking(False)
        self.port: int = self.gcs_sock.getsockname()[1]
        self.gcs_addr: tuple[str, int] | None = None        # the latest ground station socket heard from

    def close(self) -> None:
        self.gcs_sock.close()
        self.vehicle_sock.close()


def proxy_main(vehicle_addrs: list[tuple[str, int]], loss: float, seed: int, ports_out, stop, stats_out,
               max_wall_s: float) -> None:
    """Relay every vehicle's UDP link, dropping `loss` of the datagrams in each direction (one seeded generator
    per direction); report the relay ports on `ports_out`, the counts on `stats_out` when `stop` is set."""
    relays = [_Relay(a) for a in vehicle_addrs]
    rng = {"up": random.Random(seed * 2 + 1), "down": random.Random(seed * 2 + 2)}
    counts = {"up_forwarded": 0, "up_dropped": 0, "down_forwarded": 0, "down_dropped": 0, "send_errors": 0}
    sel = selectors.DefaultSelector()
    for r in relays:
        sel.register(r.gcs_sock, selectors.EVENT_READ, (r, "up"))
        sel.register(r.vehicle_sock, selectors.EVENT_READ, (r, "down"))
    ports_out.put([r.port for r in relays])
    deadline = time.monotonic() + max_wall_s
    try:
        while not stop.is_set() and time.monotonic() < deadline:
            for key, _ in sel.select(0.2):
                relay, direction = key.data
                sock = key.fileobj
                for _ in range(64):                       # bounded per wake-up; the rest on the next select
                    try:
                        data, addr = sock.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:                       # e.g. ECONNREFUSED from an earlier send
                        counts["send_errors"] += 1
                        break
                    if direction == "up":
                        relay.gcs_addr = addr
                    if rng[direction].random() < loss:
                        counts[f"{direction}_dropped"] += 1
                        continue
                    target = relay.vehicle_addr if direction == "up" else relay.gcs_addr
                    if target is None:
                        continue
                    try:
                        (relay.vehicle_sock if direction == "up" else relay.gcs_sock).sendto(data, target)
                        counts[f"{direction}_forwarded"] += 1
                    except OSError:                       # the ground station's socket is gone (between missions)
                        counts["send_errors"] += 1
    except KeyboardInterrupt:
        pass
    finally:
        sel.close()
        for r in relays:
            r.close()
        stats_out.put(counts)


# ---- fuzz frames -------------------------------------------------------------------------------------
# hostile messages: those a vehicle handles, with signing set-up instead of GPS input
HOSTILE = [c for c in HANDLED if c is not mav.MAVLink_gps_raw_int_message] + [mav.MAVLink_setup_signing_message]
UNKNOWN_COMMANDS = [31010, 31011, 31012, 31013, 31014]      # MAV_CMD_USER_1..5: answered UNSUPPORTED


def hostile_message(rng: random.Random, victim: int) -> mav.MAVLink_message:
    """`swarm_testing.fuzz.random_message` at `victim`: arming, takeoffs, mode changes, parameter writes, mission
    protocol and signing set-up included, so only for a vehicle no ground station flies."""
    return random_message(rng, victim, HOSTILE)


def harmless_message(rng: random.Random, target: int, me: mav.MAVLink) -> mav.MAVLink_message:
    """A well-formed message that changes nothing a flying ground station relies on: another sysid's heartbeat
    (not the GCS's 255, so no failsafe timer is reset), commands for another system or unknown commands,
    parameter reads, TIMESYNC, MAVFTP (NAKed), a parameter list (answered, paced, to every peer)."""
    k = rng.randrange(8)
    if k == 0:
        return me.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    if k == 1:
        return me.command_long_encode(rng.choice([200, 254, 77]), 1, rng.choice(COMMANDS), 0, 1, 0, 0, 0, 0, 0, 0)
    if k == 2:
        return me.command_long_encode(target, 1, rng.choice(UNKNOWN_COMMANDS), 0, *[rng.choice(SPECIAL)] * 7)
    if k == 3:
        return me.param_request_read_encode(target, 1, rng.choice([b"ATC_RAT_RLL_P", b"NO_SUCH_PARAM"]), -1)
    if k == 4:
        return me.timesync_encode(0, rng.randrange(1, 2**62))
    if k == 5:
        return me.file_transfer_protocol_encode(0, target, 1, list(rng.randbytes(251)))
    if k == 6 and rng.random() < 0.02:
        return me.param_request_list_encode(target, 1)
    return me.set_position_target_local_ned_encode(0, rng.choice([200, 254]), 1, 1, 0x0DC7, *[0.0] * 11)


@dataclass
class FuzzCounts:
    udp_datagrams: int = 0
    udp_bytes: int = 0
    tcp_bytes: int = 0
    tcp_connections: int = 0
    tcp_refused: int = 0            # connections the sim closed at once or refused (its client cap)
    udp_sources: int = 0            # distinct UDP source ports used
    malformed: int = 0              # mutated or truncated frames sent
    garbage: int = 0                # random byte strings sent
    hostile: int = 0                # valid frames with random values (at the victim only)
    harmless: int = 0               # valid frames that change nothing (at the flown vehicles)
    received_bytes: int = 0         # telemetry the vehicles sent back to the fuzzer


class Fuzzer:
    """Sends a mix of bad and hostile traffic to `vehicles` (a list of (sysid, udp_port, tcp_port)); the last one
    is the victim that also gets valid-but-hostile frames. Paced by `step()`, about `rate_hz` sends a second."""

    UDP_SOURCE_S = 5.0           # a new UDP source port this often (new parser and peer entries in the sim)
    TCP_CHURN_S = 2.0            # a short-lived TCP connection this often
    TCP_MAX_OPEN = 4

    def __init__(self, vehicles: list[tuple[int, int, int]], seed: int, rate_hz: float = 100.0) -> None:
        self.vehicles, self.victim = vehicles[:-1], vehicles[-1]
        self.rng = random.Random(seed)
        self.rate_hz = rate_hz
        self.me = mav.MAVLink(None, srcSystem=250, srcComponent=1)
        self.counts = FuzzCounts()
        self.udp: socket.socket | None = None
        self.udp_since = 0.0
        self.tcp: dict[socket.socket, float] = {}                 # open connection -> when to close it
        self.persistent: dict[str, socket.socket | None] = {"victim": None, "flown": None}
        self.next_churn = 0.0

    # -- what to send
    def _bad_bytes(self, base: bytes) -> bytes:
        r = self.rng.random()
        if r < 0.3:
            self.counts.garbage += 1
            return self.rng.randbytes(self.rng.randrange(1, 400))
        if r < 0.35:
            self.counts.garbage += 1
            return self.rng.randbytes(self.rng.randrange(2049, 4096))       # longer than the sim reads
        self.counts.malformed += 1
        return mutate(self.rng, base)

    def flown_bytes(self, sysid: int) -> bytes:
        """Bytes for a flown vehicle: bad ones, or harmless valid frames, or both in one datagram."""
        frame = harmless_message(self.rng, sysid, self.me).pack(self.me, force_mavlink1=self.rng.random() < 0.1)
        if self.rng.random() < 0.3:
            self.counts.harmless += 1
            return frame
        data = self._bad_bytes(frame)
        if self.rng.random() < 0.2:
            data += harmless_message(self.rng, sysid, self.me).pack(self.me)
            self.counts.harmless += 1
        return data

    def victim_bytes(self) -> bytes:
        msg = hostile_message(self.rng, self.victim[0])
        frame = msg.pack(self.me, force_mavlink1=msg.id < 256 and self.rng.random() < 0.1)   # v1 ids are 1 byte
        if self.rng.random() < 0.6:
            self.counts.hostile += 1
            return frame
        return self._bad_bytes(frame)

    # -- sockets
    def _udp_socket(self, now: float) -> socket.socket:
        if self.udp is None or now - self.udp_since > self.UDP_SOURCE_S:
            if self.udp is not None:
                self.udp.close()
            self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.udp.bind(("127.0.0.1", 0))
            self.udp.setblocking(False)
            self.udp_since = now
            self.counts.udp_sources += 1
        return self.udp

    def _connect(self, port: int) -> socket.socket | None:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=1.0)
        except OSError:
            self.counts.tcp_refused += 1
            return None
        s.setblocking(False)
        self.counts.tcp_connections += 1
        return s

    def _tcp_send(self, s: socket.socket, data: bytes) -> bool:
        try:
            self.counts.tcp_bytes += s.send(data)
            return True
        except BlockingIOError:
            return True                              # the sim reads at its own pace; drop this piece
        except OSError:
            return False

    def _drain(self, s: socket.socket) -> bool:
        """Read what the vehicle sent back; False once the connection is gone."""
        for _ in range(16):
            try:
                data = s.recv(65536)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                return False
            if not data:
                return False
            self.counts.received_bytes += len(data)
        return True

    @staticmethod
    def _close(s: socket.socket, reset: bool) -> None:
        if reset:                                    # RST instead of FIN
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
        s.close()

    # -- one step
    def step(self, now: float) -> None:
        rng = self.rng
        udp = self._udp_socket(now)
        if rng.random() < 0.5:
            sysid, port, _ = rng.choice(self.vehicles)
            data = self.flown_bytes(sysid)
        else:
            port, data = self.victim[1], self.victim_bytes()
        try:
            udp.sendto(data, ("127.0.0.1", port))
            self.counts.udp_datagrams += 1
            self.counts.udp_bytes += len(data)
        except OSError:
            pass
        self._drain(udp)
        for role, port in (("victim", self.victim[2]), ("flown", rng.choice(self.vehicles)[2])):
            s = self.persistent[role]
            if s is None or not self._drain(s):
                if s is not None:
                    s.close()
                s = self.persistent[role] = self._connect(port)
            if s is not None and rng.random() < 0.3:
                data = self.victim_bytes() if role == "victim" else self.flown_bytes(rng.choice(self.vehicles)[0])
                if not self._tcp_send(s, data):
                    s.close()
                    self.persistent[role] = None
        if now >= self.next_churn and len(self.tcp) < self.TCP_MAX_OPEN:
            self.next_churn = now + self.TCP_CHURN_S
            sysid, _, port = rng.choice(self.vehicles + [self.victim])
            s = self._connect(port)
            if s is not None:
                self._tcp_send(s, self.flown_bytes(sysid)[:rng.randrange(1, 300)])
                self.tcp[s] = now + rng.uniform(0.0, 6.0)
        for s, close_at in list(self.tcp.items()):
            alive = self._drain(s)
            if not alive or now >= close_at:
                del self.tcp[s]
                self._close(s, reset=alive and rng.random() < 0.5)

    def close(self) -> None:
        for s in [self.udp, *self.persistent.values(), *self.tcp]:
            if s is not None:
                s.close()
        self.tcp.clear()


def fuzz_main(vehicles: list[tuple[int, int, int]], seed: int, rate_hz: float, stop, stats_out,
              max_wall_s: float) -> None:
    fuzzer = Fuzzer(vehicles, seed, rate_hz)
    period = 1.0 / rate_hz
    deadline = time.monotonic() + max_wall_s
    next_t = time.monotonic()
    try:
        while not stop.is_set() and (now := time.monotonic()) < deadline:
            fuzzer.step(now)
            next_t = max(next_t + period, now - 1.0)       # no burst after a stall
            time.sleep(max(0.0, next_t - time.monotonic()))
    except KeyboardInterrupt:
        pass
    finally:
        fuzzer.close()
        stats_out.put(vars(fuzzer.counts))


# ---- the ground station ------------------------------------------------------------------------------
def _wpl_square(center_enu: tuple[float, float], alt_m: float, half_m: float) -> str:
    """A QGC WPL 110 square around `center_enu` (ENU metres from the scenario's home) at `alt_m` above home, ending
    over the centre (no LAND item: the mission's land step lands it)."""
    m_per_deg_lon = M_PER_DEG_LAT * math.cos(math.radians(HOME_LAT))
    x0, y0 = center_enu

    def latlon(x: float, y: float) -> str:
        return f"{HOME_LAT + y / M_PER_DEG_LAT:.7f}\t{HOME_LON + x / m_per_deg_lon:.7f}"
    corners = [(x0 - half_m, y0 - half_m), (x0 + half_m, y0 - half_m), (x0 + half_m, y0 + half_m),
               (x0 - half_m, y0 + half_m), (x0, y0)]
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME_LAT}\t{HOME_LON}\t488.0\t1",
             f"1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t{alt_m}\t1"]
    lines += [f"{i + 2}\t0\t3\t16\t0\t0.3\t0\t0\t{latlon(x, y)}\t{alt_m}\t1" for i, (x, y) in enumerate(corners)]
    return "\n".join(lines) + "\n"


def write_mission(directory: Path, sysids: list[int]) -> Path:
    """The soak mission: every step kind a scripted `swarm fly` mission uses except run_policy, away from the
    spawn grid (where the victim vehicle sits), ending landed; a failed vehicle lands and the others go on."""
    (directory / "square.waypoints").write_text(_wpl_square((-8.0, 0.0), 3.0, 1.0))
    urls = "\n".join(f"  {s}: udpout:127.0.0.1:1" for s in sysids)        # replaced by the relay ports
    path = directory / "soak_mission.yaml"
    path.write_text(f"""name: soak
urls:
{urls}
on_failure: land_that_one
steps:
  - wait_ready: {{timeout: 60}}
  - set_param: {{name: GUID_TIMEOUT, value: 3}}
  - set_mode: {{mode: GUIDED}}               # the last mission left them in LAND, where arming is refused
  - arm: {{}}
  - takeoff: {{alt: 1.5}}
  - goto: {{formation: grid, spacing: 1.5, center: [-8, 0, 1.5], tolerance: 0.3}}
  - velocity: {{vel: [0.0, 0.5, 0.0], duration: 3}}
  - goto: {{formation: circle, spacing: 1.5, center: [-8, 0, 2.0], tolerance: 0.3}}
  - hold: {{seconds: 2}}
  - auto_mission: {{file: square.waypoints, vehicles: [{sysids[0]}], timeout: 120}}
  - land: {{}}
""")
    return path


def _land_leftovers(gs, log: logging.Logger) -> list[int]:
    """After a failed mission: land whatever is still armed, so the next mission starts on the ground."""
    left = [v for v in gs.vehicles if v.state.armed]
    for v in left:
        try:
            v.land(timeout_sim_s=60)
        except Exception as exc:           # noqa: BLE001 - logged; the next mission's wait_ready/arm copes
            log.warning("vehicle %d: could not land after the mission: %s", v.sysid, exc)
    return [v.sysid for v in left]


def gcs_main(mission_path: str, urls: dict[int, str], workdir: str, stop, events, max_wall_s: float) -> None:
    """Fly the mission again and again until `stop` is set (finishing the one in progress); put a dict on `events`
    when each starts and ends. A mission that raises is reported as unclean with its traceback."""
    from ground_station.mission_file import load_mission_file
    from ground_station.mission_runner import MissionRunner
    from ground_station.station import GroundStation

    class ReportingStation(GroundStation):
        """A GroundStation that also tells the soak which step each mission is on (its hang watchdog)."""

        def event(self, topic, payload, level=None) -> None:
            super().event(topic, payload, level)
            if topic == "mission/step":
                events.put({"event": "step", "index": index, "step": payload["index"], "kind": payload["kind"]})

    work = Path(workdir)
    logging.basicConfig(filename=str(work / "gcs.log"), level=logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    log = logging.getLogger("soak.gcs")
    deadline = time.monotonic() + max_wall_s
    index = 0
    try:
        while not stop.is_set() and time.monotonic() < deadline:
            index += 1
            mission = load_mission_file(mission_path)
            mission.urls = dict(urls)
            log_path = work / f"mission-{index}.mcap"
            events.put({"event": "start", "index": index, "wall": time.time()})
            report: dict = {"event": "end", "index": index}
            t0 = time.monotonic()
            try:
                with ReportingStation(mission.urls, log_path, {"mission": mission.name}) as gs:
                    result = MissionRunner(gs, mission).run()
                    report["landed_after"] = [] if result.success else _land_leftovers(gs, log)
                result.log_incomplete = gs.log_incomplete
                log.info("mission %d: %s", index, result.summary())
                report.update(success=result.success, steps_done=result.steps_done, steps_total=result.steps_total,
                              failed=dict(result.failed), notes=list(result.notes),
                              log_incomplete=result.log_incomplete,
                              clean=not any("internal error" in r for r in result.failed.values()))
            except Exception as exc:       # noqa: BLE001 - reported as an unclean end, the soak goes on
                log.exception("mission %d raised", index)
                report.update(success=False, clean=False, error=f"{exc.__class__.__name__}: {exc}",
                              traceback=traceback.format_exc())
            report["duration_s"] = time.monotonic() - t0
            report["log_bytes"] = log_path.stat().st_size if log_path.exists() else 0
            log_path.unlink(missing_ok=True)          # the disk is shared: keep the figures, not the logs
            events.put(report)
    except KeyboardInterrupt:
        pass
    finally:
        events.put({"event": "exit", "missions": index})
