"""`swarm sim`: every simulated quadrotor served as an ArduCopter-compatible MAVLink vehicle.

One process, one lockstep loop: physics and autopilots step on the sim clock; between ticks the
loop waits on all sockets (so commands are answered at once) until the tick's wall-clock deadline
(`speedup` = sim seconds per wall second; 0 = as fast as possible), reading each within its receive
budget per tick (sitl_runner.link_poller), so no peer can hold the loop up.
"""

from __future__ import annotations

import errno
import logging
import os
import selectors
import signal
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.events import Severity
from autopilot.mavlink.endpoint import VehicleEndpoint
from autopilot.mavlink.links import TCP_MAX_CLIENTS, UDP_PEER_TIMEOUT_S, TcpServerLink, UdpLink
from autopilot.mavlink.telemetry import VehicleView
from autopilot.params import ParamError, ParamTable
from sitl_runner.link_poller import LinkPoller
from sitl_runner.live_feed import LIVE_RATE_HZ, LiveFeed, LiveSink
from sitl_runner.swarm import SimSwarm, default_params

log = logging.getLogger("swarm.sim")
UDP_BASE_PORT, TCP_BASE_PORT, PORT_STRIDE = 14550, 5760, 10
PARAM_SAVE_INTERVAL_S = 1.0     # wall seconds between saves of a changed parameter table


class ParamDirError(OSError):
    """--param-dir cannot hold parameter files (not a directory, read-only, full): names the directory."""

    user_error = True      # swarm_cli prints it as one line, exit 2


def check_param_dir(path: str | Path) -> None:
    """Create `path` if needed and write, sync and remove a small file in it; ParamDirError if any step fails."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=path)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(b"MAV_SYSID,1\n")
                f.flush()
                os.fsync(f.fileno())
        finally:
            os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise ParamDirError(f"parameter directory {path}: cannot write there: {reason}") from None


@dataclass
class SimConfig:
    """What `swarm sim` was asked for (see swarm_cli.sim_cmd for the options)."""

    vehicles: int = 1
    scenario: str = "empty"
    model: str = "crazyflie2x"
    seed: int = 0
    speedup: float = 1.0
    outs: list[tuple[str, int]] = field(default_factory=list)
    sysid_base: int = 1
    params_file: str | None = None
    param_dir: str | None = "params"
    bind: str = "127.0.0.1"
    udp_base: int = UDP_BASE_PORT
    tcp_base: int = TCP_BASE_PORT
    signing_key: bytes | None = None
    physics_hz: float = 240.0
    telemetry_hz: float = 60.0
    sensor_preset: str | None = None
    tcp_max_clients: int = TCP_MAX_CLIENTS       # per vehicle's TCP port
    udp_peer_timeout_s: float = UDP_PEER_TIMEOUT_S   # wall s: a silent UDP sender gets no more telemetry


@dataclass
class LoopStats:
    """Loop timing: a deadline miss is a physics tick finished more than one tick period late."""

    ticks: int = 0
    deadline_misses: int = 0
    max_lateness_s: float = 0.0
    wall_s: float = 0.0
    sim_s: float = 0.0

    @property
    def achieved_speedup(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


class SwarmServer:
    """All vehicles of one `swarm sim`: the lockstep SimSwarm, one VehicleEndpoint per vehicle, its sockets."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        params = [self._initial_params(i) for i in range(cfg.vehicles)]
        self.swarm = SimSwarm(cfg.vehicles, cfg.scenario, cfg.model, cfg.seed, cfg.physics_hz, params=params,
                              sysid_base=cfg.sysid_base, sensor_preset=cfg.sensor_preset)
        home = self.swarm.world.scenario.home
        origin = (home.lat_deg, home.lon_deg, home.alt_m)
        boot = time.time()
        self._saved_versions = [ap.params.version for ap in self.swarm.vehicles]
        self._save_failures: list[set[int]] = [set() for _ in self.swarm.vehicles]   # errnos warned, per vehicle
        self._last_save_s = 0.0
        self.selector = selectors.DefaultSelector()
        self.poller = LinkPoller(self.selector)
        self.endpoints: list[VehicleEndpoint] = []
        self.udp: list[UdpLink] = []
        self.tcp: list[TcpServerLink] = []
        try:
            for i, ap in enumerate(self.swarm.vehicles):
                ep = VehicleEndpoint(ap, self.sysid(i), origin, boot, cfg.signing_key, self._signing_state_path(i))
                udp = UdpLink(cfg.bind, [("127.0.0.1", cfg.udp_base + PORT_STRIDE * i), *cfg.outs],
                              peer_timeout_s=cfg.udp_peer_timeout_s)
                udp.on_overflow = lambda n, e=ep: e.count_link_drops("rx_overflow", n)
                self.udp.append(udp)
                tcp = TcpServerLink(cfg.bind, cfg.tcp_base + PORT_STRIDE * i if cfg.tcp_base else 0,
                                    cfg.tcp_max_clients)
                self.tcp.append(tcp)
                ep.links = [udp, tcp]
                self.poller.add_udp(udp, ep.handle_bytes)
                self.poller.add_tcp(tcp, ep.handle_bytes)
                self.endpoints.append(ep)
            if cfg.param_dir:
                check_param_dir(cfg.param_dir)      # last, so a start refused for a port creates no directory
        except (OSError, ValueError):      # a port in use, a bad signing state file, --param-dir unusable
            self._close_links()
            self.swarm.close()
            raise
        self.telemetry_every = max(1, round(cfg.physics_hz / cfg.telemetry_hz))
        self.stats = LoopStats()
        self.collisions = 0
        self.running = False
        self.live_feed: LiveFeed | None = None

    def attach_live_view(self, sink: LiveSink, rate_hz: float = LIVE_RATE_HZ) -> LiveFeed:
        """Publish every vehicle's truth, the scene and STATUSTEXTs to `sink` from the loop (sitl_runner.live_feed)."""
        self.live_feed = LiveFeed(self, sink, rate_hz)
        return self.live_feed

    def sysid(self, i: int) -> int:
        return self.cfg.sysid_base + i

    def _param_path(self, i: int) -> Path | None:
        return Path(self.cfg.param_dir) / f"vehicle{self.sysid(i)}.parm" if self.cfg.param_dir else None

    def _signing_state_path(self, i: int) -> Path | None:
        """Where vehicle i keeps its signing clock between runs (with a key and a --param-dir)."""
        if not (self.cfg.param_dir and self.cfg.signing_key):
            return None
        return Path(self.cfg.param_dir) / f"vehicle{self.sysid(i)}.signing.json"

    def _initial_params(self, i: int) -> ParamTable:
        from sitl.vehicle_model import load_vehicle_model
        table = default_params(load_vehicle_model(self.cfg.model), self.sysid(i))
        saved = self._param_path(i)
        if saved is not None and saved.is_file():
            table.load(saved)
        if self.cfg.params_file:
            table.load(self.cfg.params_file)
        table.set("MAV_SYSID", self.sysid(i))
        return table

    def vehicle_table(self) -> str:
        """The table `swarm sim` prints on start: sysid, UDP push target, UDP local address, TCP server."""
        rows = ["sysid  udp push target        udp local          tcp server"]
        for i, (udp, tcp) in enumerate(zip(self.udp, self.tcp, strict=True)):
            host, port = udp.sock.getsockname()
            rows.append(f"{self.sysid(i):<6} 127.0.0.1:{self.cfg.udp_base + PORT_STRIDE * i:<12} "
                        f"{host}:{port:<10} {self.cfg.bind}:{tcp.port}")
        return "\n".join(rows)

    # ---- io ---------------------------------------------------------------------------------
    def _service_io(self, timeout_s: float) -> None:
        self.poller.poll(timeout_s)            # within this tick's receive budget (sitl_runner.link_poller)

    def _view(self, i: int) -> VehicleView:
        w, fc = self.swarm.world, self.swarm.fc
        s, st = w.sensor_sample, w.state
        return VehicleView(
            s.time_s, fc.pos_est[i], s.vel_m_s[i], s.att_quat[i], s.gyro_rad_s[i], s.accel_m_s2[i],
            float(s.baro_alt_m[i]), s.ranges_m[i], float(w.range_max[i]), fc.motor_cmd[i],
            float(fc.state.thrust_ratio[i]), st.pos_m[i], st.vel_m_s[i], st.quat[i], st.ang_vel_body_rad_s[i])

    def _update_endpoints(self, tick: int | None = None) -> None:
        """Endpoint updates at telemetry_hz; with `tick`, only the vehicles whose turn it is (vehicle i on ticks
        where (tick + i) % telemetry_every == 0), so a swarm's telemetry work is spread over the ticks."""
        now_s = self.swarm.time_s
        first, step = (0, 1) if tick is None else ((-tick) % self.telemetry_every, self.telemetry_every)
        for i in range(first, len(self.endpoints), step):
            ep = self.endpoints[i]
            if ep.idle(now_s):
                ep.now_s = now_s            # nothing due: only its clock moves, and no view is built
            else:
                ep.update(self._view(i))
        self._save_changed_params()

    def _save_changed_params(self, force: bool = False) -> None:
        """Persist parameter tables that changed (at most once per PARAM_SAVE_INTERVAL_S), as ArduPilot writes
        a PARAM_SET to its EEPROM at once: a killed process keeps what the GCS set."""
        if not self.cfg.param_dir:
            return
        now = time.monotonic()
        if not force and now - self._last_save_s < PARAM_SAVE_INTERVAL_S:
            return
        for i, ep in enumerate(self.endpoints):
            version = ep.ap.params.version
            if force or version != self._saved_versions[i]:
                path = self._param_path(i)
                if path is not None and not self._save_params_file(i, path):
                    continue                      # kept in memory; tried again at the next interval
                self._saved_versions[i] = version
        self._last_save_s = now

    def _save_params_file(self, i: int, path: Path) -> bool:
        """Write vehicle i's table to `path` (via a temporary file, so a failed write leaves the old file).
        A failure (disk full, file too large, directory gone) never stops the sim: the values stay set in
        memory and the vehicle sends one STATUSTEXT warning per kind of failure until a save succeeds."""
        tmp = path.with_suffix(".parm.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.endpoints[i].ap.params.save(tmp)
            tmp.replace(path)
        except OSError as exc:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            kind = exc.errno if exc.errno is not None else -1
            if kind not in self._save_failures[i]:
                self._save_failures[i].add(kind)
                reason = exc.strerror or errno.errorcode.get(kind, str(exc))
                self.endpoints[i].say(Severity.WARNING, f"Params not saved: {reason}")
                log.warning("vehicle %d: parameters not saved to %s: %s (kept in memory)", self.sysid(i), path,
                            reason)
            return False
        if self._save_failures[i]:
            self._save_failures[i].clear()
            log.info("vehicle %d: parameters saved to %s again", self.sysid(i), path)
        return True

    # ---- the loop ---------------------------------------------------------------------------
    def run(self, duration_s: float | None = None, install_signals: bool = True) -> LoopStats:
        """Run until stopped (SIGINT/SIGTERM or `stop()`) or for `duration_s` of sim time."""
        if install_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: self.stop())
        self.running = True
        dt = self.swarm.world.dt
        period = dt / self.cfg.speedup if self.cfg.speedup > 0 else 0.0
        end_tick = None if duration_s is None else self.stats.ticks + int(round(duration_s / dt))
        start_wall, start_sim = time.perf_counter(), self.swarm.time_s
        first_tick = self.stats.ticks
        self._update_endpoints()
        while self.running and (end_tick is None or self.stats.ticks < end_tick):
            k = self.stats.ticks - first_tick + 1
            deadline = start_wall + k * period
            self.poller.start_tick(period)
            now = time.perf_counter()
            if period > 0 and now < deadline:
                while now < deadline:
                    self._service_io(deadline - now)
                    now = time.perf_counter()
            else:
                self._service_io(0.0)
            self.swarm.step()
            self.stats.ticks += 1
            if self.swarm.world.events:
                self._report_collisions()
            self._update_endpoints(self.stats.ticks)
            if self.live_feed is not None:
                self.live_feed.publish()
            if period > 0:
                lateness = time.perf_counter() - deadline
                if lateness > period:
                    self.stats.deadline_misses += 1
                self.stats.max_lateness_s = max(self.stats.max_lateness_s, lateness)
        self.stats.wall_s += time.perf_counter() - start_wall
        self.stats.sim_s += self.swarm.time_s - start_sim
        return self.stats

    def _report_collisions(self) -> None:
        """Contacts with obstacles or other vehicles, and crashes, as STATUSTEXT from the vehicles involved
        (touching the ground to land is not reported)."""
        for e in self.swarm.world.pop_events():
            if e.kind == "ground" and not e.crashed:
                continue
            what = {"vehicle": f"vehicle {self.sysid(e.other)}" if e.other is not None else "vehicle",
                    "obstacle": f"obstacle {e.other}", "ground": "ground"}[e.kind]
            text = f"Collision: {what} at {e.impact_speed_m_s:.1f} m/s{' (crash)' if e.crashed else ''}"
            self.collisions += 1
            severity = Severity.CRITICAL if e.crashed else Severity.WARNING
            self.endpoints[e.vehicle].say(severity, text)   # once per collision
            log.warning("vehicle %d: %s", self.sysid(e.vehicle), text)

    def stop(self) -> None:
        """Ask a running `run()` to return after the current tick (signal handlers call this)."""
        self.running = False

    def save_params(self) -> None:
        """Write every vehicle's parameters to --param-dir (on shutdown); a failure is logged, never raised."""
        self._save_changed_params(force=True)
        unsaved = [self.sysid(i) for i, failed in enumerate(self._save_failures) if failed]
        if unsaved:
            log.error("parameters of vehicles %s could not be saved to %s", unsaved, self.cfg.param_dir)

    def _close_links(self) -> None:
        for link in [*self.udp, *self.tcp]:
            link.close()
        self.selector.close()

    def close(self) -> None:
        """Save parameters, close every socket and the physics world."""
        try:
            self.save_params()
        finally:
            for ep in self.endpoints:
                ep.close()
            self._close_links()
            self.swarm.close()


__all__ = ["SimConfig", "SwarmServer", "LoopStats", "ParamError", "ParamDirError", "check_param_dir"]
