"""`swarm sim`: every simulated quadrotor served as an ArduCopter-compatible MAVLink vehicle.

One process, one lockstep loop: physics and autopilots step on the sim clock; between ticks the
loop waits on all sockets (so commands are answered at once) until the tick's wall-clock deadline
(`speedup` = sim seconds per wall second; 0 = as fast as possible), reading each within its receive
budget per tick (sitl_runner.link_poller), so no peer can hold the loop up. A loop that falls behind runs
ticks back to back, but makes up at most MAX_CATCH_UP_S of lag (ArduPilot SITL caps its sleep debt at
100 ms the same way): after a stall, wall-clock clients do not see seconds of sim time pass in a burst.

Every socket is bound by the server itself (port 0 picks a free one) and reported by `ports()`, so a
caller never has to guess a free port. Another thread (a test, `swarm_testing.SwarmSim`, the control
socket of `swarm sim --control`) may `pause()`, `resume()` and `run_for()` the loop: with pace "client" the
sim starts paused and advances only in `run_for`. While paused, sim time stands still but the sockets are
still served (commands are answered, stamped with the frozen time); nothing that is due on the sim clock
(heartbeats, streams, timeouts) happens until time moves again.
"""

from __future__ import annotations

import errno
import heapq
import itertools
import json
import logging
import math
import os
import selectors
import signal
import socket
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from autopilot.events import Severity
from autopilot.mavlink.endpoint import COMPONENT_ID, VehicleEndpoint
from autopilot.mavlink.links import TCP_MAX_CLIENTS, UDP_PEER_TIMEOUT_S, TcpServerLink, UdpLink
from autopilot.mavlink.stream_kernel import SwarmEncoder
from autopilot.mavlink.stream_kernel import warm as warm_stream_kernel
from autopilot.mavlink.streams import StreamTable
from autopilot.mavlink.telemetry import SwarmSnapshot
from autopilot.mavlink.udp_sender import UdpSender
from autopilot.mavlink.udp_sender import available as udp_sender_available
from autopilot.params import ParamError, ParamTable
from sitl_runner.control import ControlServer
from sitl_runner.faults import LinkFault, SimFaults
from sitl_runner.link_poller import LinkPoller
from sitl_runner.live_feed import LIVE_RATE_HZ, LiveFeed, LiveSink
from sitl_runner.swarm import SimSwarm, default_params, swarm_sim_params

log = logging.getLogger("swarm.sim")
UDP_BASE_PORT, TCP_BASE_PORT, PORT_STRIDE = 14550, 5760, 10
PARAM_SAVE_INTERVAL_S = 1.0     # wall seconds between saves of a changed parameter table
PACES = ("wall", "client")
HEARTBEAT_ID = 0
PAUSED_POLL_S = 0.1             # longest wait on the sockets while paused (the wake-up socket cuts it short)
# at speedup 0 the sockets are read at most this often (wall s) while nothing arrives: an 8-vehicle tick takes
# ~40 us and each empty epoll_wait 1-4 us of it (a syscall after the physics' work); a reply waits 0.1 ms at most
FREE_RUN_POLL_S = 100e-6
MAX_CATCH_UP_S = 0.1            # after a stall, at most this much wall-clock lag is made up by running fast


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
    udp_base: int = UDP_BASE_PORT   # vehicle i pushes to 127.0.0.1:udp_base + 10 i; 0 = no such push target
    tcp_base: int = TCP_BASE_PORT   # vehicle i's TCP server on tcp_base + 10 i; 0 = a free port picked per vehicle
    signing_key: bytes | None = None
    physics_hz: float = 240.0
    telemetry_hz: float = 60.0
    sensor_preset: str | None = None
    tcp_max_clients: int = TCP_MAX_CLIENTS       # per vehicle's TCP port
    udp_peer_timeout_s: float = UDP_PEER_TIMEOUT_S   # wall s: a silent UDP sender gets no more telemetry
    pace: str = "wall"              # "wall": run at `speedup`; "client": start paused, advance only in run_for()
    control: bool = False           # open the control socket (sitl_runner.control) on 127.0.0.1, a free port
    param_values: dict[int, dict[str, float]] = field(default_factory=dict)   # sysid -> {name: value}, last word
    sleep_at_rest: bool = True      # vehicles at rest with motors stopped sleep in PyBullet (sitl.parking)
    send_thread: bool = True        # UDP sends from a background thread (autopilot.mavlink.udp_sender; Linux)


@dataclass(frozen=True)
class VehiclePorts:
    """Where one vehicle can be reached: its own UDP socket (reply-to-sender: `udpout:host:udp_port` from the
    client's side) and its TCP server, both bound by the server, plus the UDP push targets it sends to."""

    sysid: int
    host: str
    udp_port: int
    tcp_port: int
    push_targets: tuple[tuple[str, int], ...]

    def as_dict(self) -> dict:
        return {"sysid": self.sysid, "host": self.host, "udp": self.udp_port, "tcp": self.tcp_port,
                "push": [f"{h}:{p}" for h, p in self.push_targets]}


@dataclass
class LoopStats:
    """Loop timing: a deadline miss is a physics tick finished more than one tick period late."""

    ticks: int = 0
    deadline_misses: int = 0
    max_lateness_s: float = 0.0
    wall_s: float = 0.0             # wall time spent stepping (time paused not counted)
    sim_s: float = 0.0
    paused_wall_s: float = 0.0

    @property
    def achieved_speedup(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


RANGES_PER_TICK = 16      # vehicles whose range finders are cast in one tick, at most about
MODES_PER_TICK = 32       # vehicles whose mode logic runs in one tick, at most about


def phase_groups(n: int, every: int, most: int) -> list[list[int]] | None:
    """n vehicles' turns over a period of `every` ticks, at most about `most` a tick: groups (vehicle i in group
    i % groups) at evenly spaced ticks, so each vehicle keeps the rate; None when they fit one tick."""
    groups = min(every, -(-n // most)) if most > 0 else 1
    if groups <= 1:
        return None
    turns: list[list[int]] = [[] for _ in range(every)]
    for g in range(groups):
        turns[g * every // groups] = list(range(g, n, groups))
    return turns


def spread_over_ticks(swarm: SimSwarm) -> None:
    """Big swarms' range finders and mode logic in groups at their own phases of the same rates: 128 vehicles'
    rays cast, or their Python modes run, in one tick took milliseconds, more than a tick at 1x (up to
    RANGES_PER_TICK and MODES_PER_TICK vehicles they stay on one tick, as in the in-process envs)."""
    sensors, fc = swarm.world.sensors, swarm.fc
    sensors.set_range_turns(phase_groups(swarm.n, sensors.range_every, RANGES_PER_TICK))
    fc.set_mode_turns(phase_groups(swarm.n, fc.mode_every, MODES_PER_TICK))


class SwarmServer:
    """All vehicles of one `swarm sim`: the lockstep SimSwarm, one VehicleEndpoint per vehicle, its sockets."""

    def __init__(self, cfg: SimConfig) -> None:
        if cfg.pace not in PACES:
            raise ValueError(f"pace must be one of {', '.join(PACES)}, got {cfg.pace!r}")
        self.cfg = cfg
        params = [self._initial_params(i) for i in range(cfg.vehicles)]
        self.swarm = SimSwarm(cfg.vehicles, cfg.scenario, cfg.model, cfg.seed, cfg.physics_hz, params=params,
                              sysid_base=cfg.sysid_base, sensor_preset=cfg.sensor_preset)
        self.swarm.world.sleep_at_rest = cfg.sleep_at_rest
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
        self.sender: UdpSender | None = None      # started by run(), after the first heartbeat
        self.link_faults: list[LinkFault] = []
        try:
            # as fast as possible there is no tick deadline to protect: every vehicle's streams on one phase and
            # all endpoints updated on the same ticks, so a rate's telemetry of the whole swarm is one batch (one
            # stream kernel call, the code hot): half the MAVLink CPU per vehicle of the spread-out schedule. Paced,
            # each vehicle has its own phase and turn, so no tick carries the whole swarm's telemetry.
            self.batch_telemetry = cfg.speedup <= 0
            self.stream_table = StreamTable(cfg.vehicles)       # every vehicle's stream schedule, a row each
            for i, ap in enumerate(self.swarm.vehicles):
                ep = VehicleEndpoint(ap, self.sysid(i), origin, boot, cfg.signing_key, self._signing_state_path(i),
                                     stream_phase=0.0 if self.batch_telemetry else None,
                                     stream_table=self.stream_table, stream_row=i)
                push = [("127.0.0.1", cfg.udp_base + PORT_STRIDE * i)] if cfg.udp_base else []
                udp = UdpLink(cfg.bind, [*push, *cfg.outs], peer_timeout_s=cfg.udp_peer_timeout_s)
                udp.on_overflow = lambda n, e=ep: e.count_link_drops("rx_overflow", n)
                self.udp.append(udp)
                tcp = TcpServerLink(cfg.bind, cfg.tcp_base + PORT_STRIDE * i if cfg.tcp_base else 0,
                                    cfg.tcp_max_clients)
                self.tcp.append(tcp)
                ep.links = [udp, tcp]
                # SIM_LINK_DROP / SIM_LINK_DELAY stand between the sockets and the endpoint (sitl_runner.faults)
                fault = LinkFault(ep, lambda: self.swarm.time_s, np.random.default_rng([cfg.seed, 4, i]))
                self.link_faults.append(fault)
                self.poller.add_udp(udp, fault.on_data)
                # a new TCP client gets a HEARTBEAT at the next endpoint update instead of up to 1 s later, so
                # a client connecting sees the vehicle at once (tests, MAVSDK discovery)
                # (cast: mypy cannot infer a lambda with a default argument)
                self.poller.add_tcp(tcp, fault.on_data, on_client=cast(Callable[[socket.socket], None],
                                                                       lambda _c, e=ep: e.queue_message(HEARTBEAT_ID)))
                self.endpoints.append(ep)
            self._wake_r, self._wake_w = socket.socketpair()
            self._wake_r.setblocking(False)
            self._wake_w.setblocking(False)
            self.selector.register(self._wake_r, selectors.EVENT_READ, self._drain_wakeups)
            self.control = ControlServer(self) if cfg.control else None
            if cfg.param_dir:
                check_param_dir(cfg.param_dir)      # last, so a start refused for a port creates no directory
        except (OSError, ValueError):      # a port in use, a bad signing state file, --param-dir unusable
            self._close_links()
            self.swarm.close()
            raise
        warm_stream_kernel()               # compiled or loaded from cache before the clock starts, not mid-flight
        self.swarm.warm()                  # the same for the flight controller's and the rotors' kernels
        spread_over_ticks(self.swarm)      # the in-process envs do not: their figures stand
        self.stream_encoder = SwarmEncoder(cfg.vehicles, self.swarm.fc.targets)
        self.faults = SimFaults(self.swarm.world, [ap.params for ap in self.swarm.vehicles], self.link_faults)
        self.telemetry_every = max(1, round(cfg.physics_hz / cfg.telemetry_hz))
        self.look_ahead_s = (self.telemetry_every - 0.5) * self.swarm.world.dt
        for ep in self.endpoints:            # a vehicle's endpoint is updated every telemetry_every ticks
            ep.look_ahead_s = self.look_ahead_s
        self.stats = LoopStats()
        self._next_poll_wall = 0.0      # speedup 0: perf_counter time of the next read of the sockets
        self.collisions = 0
        self.running = False
        self.live_feed: LiveFeed | None = None
        # pacing shared with other threads: plain attribute reads in the loop, changes under `_cond`
        self._cond = threading.Condition()
        self._paused = cfg.pace == "client"
        self._target_tick = 0           # while paused, step until stats.ticks reaches this
        self._idle = False              # the loop is waiting, not stepping (paused with no steps owed)
        self._notify_at_tick: float = math.inf    # wake run_for() callers once stats.ticks reaches this
        # run_for_async callbacks, a heap on (tick, order of the request): a tick looks only at the earliest
        self._done_callbacks: list[tuple[int, int, Callable[[float], None]]] = []
        self._done_order = itertools.count()
        self._calls: deque[Callable[[], None]] = deque()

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
        # swarm sim's own defaults (onboard avoidance on) first: saved and given parameters win
        table = swarm_sim_params(default_params(load_vehicle_model(self.cfg.model), self.sysid(i)))
        saved = self._param_path(i)
        if saved is not None and saved.is_file():
            table.load(saved)
        if self.cfg.params_file:
            table.load(self.cfg.params_file)
        for name, value in self.cfg.param_values.get(self.sysid(i), {}).items():
            try:
                table.set(name, value, force=True)
            except ParamError as exc:
                raise ParamError(f"params of vehicle {self.sysid(i)}: {exc}") from None
        table.set("MAV_SYSID", self.sysid(i))
        return table

    def ports(self) -> list[VehiclePorts]:
        """Every vehicle's bound ports (known as soon as the server is constructed)."""
        out = []
        for i, (udp, tcp) in enumerate(zip(self.udp, self.tcp, strict=True)):
            host, port = udp.sock.getsockname()[:2]
            out.append(VehiclePorts(self.sysid(i), host, port, tcp.port, tuple(udp.push_targets)))
        return out

    def ports_report(self, **extra: object) -> dict:
        """The machine-readable port table (`swarm sim --ports-file`, its `ready` line)."""
        control = cast(ControlServer, self.control).port if getattr(self, "control", None) is not None else None
        return {"version": 1, "pid": os.getpid(), "bind": self.cfg.bind, "pace": self.cfg.pace,
                "speedup": self.cfg.speedup, "control": control, "vehicles": [p.as_dict() for p in self.ports()],
                **extra}

    def write_ports_file(self, path: str | Path, **extra: object) -> Path:
        """Write `ports_report()` as JSON, atomically (a reader never sees half a file)."""
        path = Path(path)
        tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(self.ports_report(**extra), indent=1) + "\n")
        tmp.replace(path)
        return path

    def vehicle_table(self) -> str:
        """The table `swarm sim` prints on start: sysid, UDP push target, UDP local address, TCP server."""
        rows = ["sysid  udp push target        udp local          tcp server"]
        for p in self.ports():
            push = f"{p.push_targets[0][0]}:{p.push_targets[0][1]}" if p.push_targets else "-"
            rows.append(f"{p.sysid:<6} {push:<22} {f'{p.host}:{p.udp_port}':<18} {self.cfg.bind}:{p.tcp_port}")
        return "\n".join(rows)

    # ---- io ---------------------------------------------------------------------------------
    def _service_io(self, timeout_s: float) -> None:
        self.poller.poll(timeout_s)            # within this tick's receive budget (sitl_runner.link_poller)
        if self.sender is not None:
            self.sender.kick()                 # the replies to what was read

    # ---- control from other threads -------------------------------------------------------------
    def _wake(self) -> None:
        try:
            self._wake_w.send(b"\0")
        except (BlockingIOError, OSError):
            pass                           # already woken (buffer full) or closed

    def _drain_wakeups(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run `fn()` in the loop's thread before its next tick (e.g. to register a socket)."""
        self._calls.append(fn)
        self._wake()

    @property
    def time_s(self) -> float:
        return self.swarm.time_s

    @property
    def paused(self) -> bool:
        return self._paused

    def _ticks_for(self, sim_s: float) -> int:
        if not sim_s >= 0:
            raise ValueError(f"sim_s must be >= 0, got {sim_s}")
        return int(round(sim_s * self.cfg.physics_hz))

    def pause(self, timeout_wall_s: float = 10.0) -> float:
        """Freeze sim time after the current tick; returns the sim time it stopped at."""
        with self._cond:
            self._target_tick = max(self._target_tick, self.stats.ticks) if self._paused else self.stats.ticks
            self._paused = True
            self._wake()
            if self.running and threading.current_thread() is not getattr(self, "_loop_thread", None):
                self._cond.wait_for(lambda: self._idle or not self.running, timeout_wall_s)
            return self.swarm.time_s

    def resume(self) -> None:
        """Let sim time run again at `speedup` (the wall-clock schedule starts afresh: no catching up)."""
        with self._cond:
            self._paused = False
            self._wake()

    def _owe_ticks(self, n: int) -> int:
        """(Under `_cond`) the tick at which `n` more ticks will have run; paused, they are owed to the loop."""
        target = max(self.stats.ticks, self._target_tick if self._paused else 0) + n
        if self._paused:
            self._target_tick = target
        self._wake()
        return target

    def run_for(self, sim_s: float, timeout_wall_s: float | None = None) -> float:
        """Advance sim time by `sim_s` and return the sim time. Paused (and with pace "client"), exactly that
        many ticks run, at `speedup`, and the sim is paused again; running, this waits for them to pass.
        Needs `run()` going in another thread. Raises TimeoutError after `timeout_wall_s` wall seconds."""
        n = self._ticks_for(sim_s)
        with self._cond:
            if not self.running:
                raise RuntimeError("the sim loop is not running (run() in another thread)")
            target = self._owe_ticks(n)
            deadline = None if timeout_wall_s is None else time.monotonic() + timeout_wall_s
            while self.stats.ticks < target and self.running:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    raise TimeoutError(f"run_for({sim_s}): sim time did not reach its target in {timeout_wall_s} "
                                       f"wall s (at {self.swarm.time_s:.3f} s)")
                self._notify_at_tick = min(self._notify_at_tick, target)
                self._cond.wait(remaining)
            return self.swarm.time_s

    def run_for_async(self, sim_s: float, on_done: Callable[[float], None]) -> None:
        """From the loop's own thread (e.g. the control socket): like run_for, but returns at once and calls
        `on_done(sim_time_s)` in the loop once the ticks have run (at once if they have: `run_for 0`, paused or
        not)."""
        n = self._ticks_for(sim_s)
        with self._cond:
            target = self._owe_ticks(n)
            if target > self.stats.ticks:
                heapq.heappush(self._done_callbacks, (target, next(self._done_order), on_done))
                self._notify_at_tick = min(self._notify_at_tick, target)
                return
        on_done(self.swarm.time_s)

    def _reached_notify_tick(self) -> None:
        with self._cond:
            self._notify_at_tick = math.inf
            self._cond.notify_all()        # run_for() callers re-check and re-arm
            heap, due = self._done_callbacks, []
            while heap and heap[0][0] <= self.stats.ticks:
                due.append(heapq.heappop(heap)[2])
            if heap:
                self._notify_at_tick = heap[0][0]
        for fn in due:
            fn(self.swarm.time_s)

    def _may_step(self) -> bool:
        return not self._paused or self.stats.ticks < self._target_tick

    def _run_calls(self) -> None:
        while self._calls:
            self._calls.popleft()()

    def _snapshot(self) -> SwarmSnapshot:
        w, fc = self.swarm.world, self.swarm.fc
        s, st = w.sensor_sample, w.state
        return SwarmSnapshot(s.time_s, fc.pos_est, s.vel_m_s, s.att_quat, s.gyro_rad_s, s.accel_m_s2, s.baro_alt_m,
                             s.ranges_m, w.range_max, fc.motor_cmd, fc.state.thrust_ratio, st.pos_m, st.vel_m_s,
                             st.quat, st.ang_vel_body_rad_s)

    def _update_endpoints(self, tick: int | None = None) -> None:
        """Endpoint updates at telemetry_hz; with `tick`, only the vehicles whose turn it is: vehicle i on ticks
        where (tick + i) % telemetry_every == 0, so a swarm's telemetry work is spread over the ticks, or, with
        batch_telemetry, every vehicle on ticks where tick % telemetry_every == 0."""
        if tick is None:
            first, step = 0, 1
        elif self.batch_telemetry:
            if tick % self.telemetry_every:
                return
            first, step = 0, 1
        else:
            first, step = (-tick) % self.telemetry_every, self.telemetry_every
        now_s = self.swarm.time_s
        snapshot = None
        started: list[VehicleEndpoint] = []           # begun: end_update sends what they hold
        sending: list[tuple[VehicleEndpoint, int, list[int]]] = []
        plain: list[int] = []                         # most rounds: streams only, due from one table call
        try:
            for i in range(first, len(self.endpoints), step):
                ep = self.endpoints[i]
                if ep.idle(now_s):
                    ep.now_s = now_s            # nothing due: only its clock moves
                    continue
                if snapshot is None:
                    snapshot = self._snapshot()
                if ep.streams_only(now_s):
                    plain.append(i)
                    continue
                slots = ep.begin_update(snapshot, i)
                started.append(ep)
                if slots:
                    sending.append((ep, i, slots))
            if plain:
                assert snapshot is not None     # (taken for the first vehicle with anything due)
                columns, starts = self.stream_table.due_rows(plain, now_s, self.look_ahead_s)
                for j, i in enumerate(plain):
                    ep = self.endpoints[i]
                    slots = ep.plain_round(snapshot, i, columns[starts[j]:starts[j + 1]])
                    if ep.holding:
                        started.append(ep)
                    if slots:
                        sending.append((ep, i, slots))
            if sending:                        # the state-derived streams of the round: one compiled call
                jobs = [(ep.encoder, i, slots, ep.m.seq, ep.sysid) for ep, i, slots in sending]
                packed = self.stream_encoder.encode(jobs, snapshot, COMPONENT_ID)
                for (ep, _, _), (frames, lengths) in zip(sending, packed, strict=True):
                    ep.take_compiled(frames, lengths)
        finally:
            for ep in started:
                ep.end_update()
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
        self._loop_thread = threading.current_thread()
        self.running = True
        dt = self.swarm.world.dt
        period = dt / self.cfg.speedup if self.cfg.speedup > 0 else 0.0
        end_tick = None if duration_s is None else self.stats.ticks + int(round(duration_s / dt))
        start_wall, start_sim, start_paused = time.perf_counter(), self.swarm.time_s, self.stats.paused_wall_s
        anchor_wall, anchor_tick = start_wall, self.stats.ticks    # the wall-clock schedule, reset after a pause
        self._update_endpoints()
        if self.sender is None and self.cfg.send_thread and udp_sender_available():
            self._start_sender()
        if self.sender is not None:
            self.sender.batching = True        # kicked once a tick and after each poll
        try:
            while self.running and (end_tick is None or self.stats.ticks < end_tick):
                if self._calls:
                    self._run_calls()
                if not self._may_step():
                    self._wait_paused()
                    anchor_wall, anchor_tick = time.perf_counter(), self.stats.ticks
                    continue
                deadline = anchor_wall + (self.stats.ticks - anchor_tick + 1) * period
                if period > 0:
                    behind = time.perf_counter() - deadline
                    if behind > MAX_CATCH_UP_S:        # forget lag beyond that, as ArduPilot's sleep debt does
                        anchor_wall += behind - MAX_CATCH_UP_S
                        deadline += behind - MAX_CATCH_UP_S
                self._tick(deadline, period)
        finally:
            if self.sender is not None:
                self.sender.batching = False
                self.sender.kick()
            with self._cond:
                self.running = False
                self._cond.notify_all()
        self.stats.wall_s += time.perf_counter() - start_wall - (self.stats.paused_wall_s - start_paused)
        self.stats.sim_s += self.swarm.time_s - start_sim
        return self.stats

    def _start_sender(self) -> None:
        """UDP sends from here on go through a background thread (autopilot.mavlink.udp_sender). Started after
        the first endpoint update, so the first HEARTBEAT goes out without waiting for its compiled loop to load
        (0.2-0.4 s); what was sent before went out at once, so nothing is overtaken."""
        self.sender = UdpSender(max_links=max(1, len(self.udp)))
        for udp in self.udp:
            udp.attach(self.sender)

    def _wait_paused(self) -> None:
        """Serve the sockets until a step is owed, resume() or stop(); tell pause() we are idle."""
        t0 = time.perf_counter()
        with self._cond:
            self._idle = True
            self._cond.notify_all()
        while self.running and not self._may_step() and not self._calls:
            self._start_tick(PAUSED_POLL_S)           # while paused each wait is a tick's worth of receive budget
            self._service_io(PAUSED_POLL_S)
        with self._cond:
            self._idle = False
        self.stats.paused_wall_s += time.perf_counter() - t0

    def _start_tick(self, period: float) -> None:
        """The receive budgets start afresh: the links' and the control socket's."""
        self.poller.start_tick(period)
        if self.control is not None:
            self.control.start_tick()

    def _tick(self, deadline: float, period: float) -> None:
        """Serve the sockets until the tick's wall-clock deadline, then step physics, autopilots and endpoints.
        Late (or at speedup 0) the sockets are read once; at speedup 0 only every FREE_RUN_POLL_S of wall time,
        or at every tick while the last read found something."""
        now = time.perf_counter()
        if period > 0 and now < deadline:
            self._start_tick(period)
            while now < deadline:
                self._service_io(deadline - now)
                now = time.perf_counter()
        elif period > 0 or now >= self._next_poll_wall or self.poller.found:
            self._start_tick(period)
            self._service_io(0.0)
            self._next_poll_wall = time.perf_counter() + FREE_RUN_POLL_S     # from the end of this read
        self.faults.apply()                # SIM_* fault parameters set since the last tick (sitl_runner.faults)
        self.swarm.step()
        self.stats.ticks += 1
        if self.swarm.world.events:
            self._report_collisions()
        self._update_endpoints(self.stats.ticks)
        if self.sender is not None:
            self.sender.kick()
        if self.live_feed is not None:
            self.live_feed.publish()
        if period > 0:
            lateness = time.perf_counter() - deadline
            if lateness > period:
                self.stats.deadline_misses += 1
            self.stats.max_lateness_s = max(self.stats.max_lateness_s, lateness)
        if self.stats.ticks >= self._notify_at_tick:
            self._reached_notify_tick()    # a run_for() is done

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
        self._wake()

    def save_params(self) -> None:
        """Write every vehicle's parameters to --param-dir (on shutdown); a failure is logged, never raised."""
        self._save_changed_params(force=True)
        unsaved = [self.sysid(i) for i, failed in enumerate(self._save_failures) if failed]
        if unsaved:
            log.error("parameters of vehicles %s could not be saved to %s", unsaved, self.cfg.param_dir)

    def _close_links(self) -> None:
        if self.sender is not None:
            self.sender.close()                # what is queued goes out before the sockets close
        for link in cast(list[UdpLink | TcpServerLink], [*self.udp, *self.tcp]):
            link.close()
        if getattr(self, "control", None) is not None:
            assert self.control is not None
            self.control.close()
        for sock in (getattr(self, "_wake_r", None), getattr(self, "_wake_w", None)):
            if sock is not None:
                sock.close()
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


__all__ = ["SimConfig", "SwarmServer", "LoopStats", "VehiclePorts", "ParamError", "ParamDirError", "PACES",
           "check_param_dir"]
