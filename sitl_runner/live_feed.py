"""The simulator's side of a live view: each vehicle's true pose and location, the scenario's obstacles
and every STATUSTEXT the vehicles send, handed to a view from the sim loop at a bounded rate.

The view is anything with the flight log's sink methods (:class:`LiveSink`); ``swarm sim --foxglove``
hands it ``ground_station.flightlog.FoxgloveLiveView``, so the live view shows the topics a flight log
holds. This module knows nothing of Foxglove and imports nothing of the ground station.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from functools import partial
from typing import TYPE_CHECKING, Any, Protocol

from frames import local_enu_to_global

if TYPE_CHECKING:
    from sitl_runner.server import SwarmServer

log = logging.getLogger("swarm.sim")
LIVE_RATE_HZ = 30.0      # publishes per sim second
FIX_RATE_HZ = 5.0        # location fixes per sim second (a map needs no more; GLOBAL_POSITION_INT's GCS rate)
MAX_WALL_HZ = 60.0       # and never more per wall second (above real time a display shows no more)


class LiveSink(Protocol):
    """What the feed calls (ground_station.flightlog.records.RecordSink has these). Times are Unix ns."""

    def add_pose(self, sysid: int, t_ns: int | None, pos_enu: Sequence[float], quat_xyzw: Sequence[float]) -> None:
        ...

    def add_fix(self, sysid: int, t_ns: int | None, lat: float, lon: float, alt: float) -> None:
        ...

    def add_scene(self, t_ns: int | None, obstacles: Sequence[Mapping[str, Any]],
                  goals: Sequence[Sequence[float]], vehicles: Mapping[int, Sequence[float]] | None = None) -> None:
        ...

    def add_statustext(self, sysid: int, t_ns: int | None, severity: int, text: str) -> None:
        ...


class LiveFeed:
    """Publishes every vehicle's ground truth to `sink` at most `rate_hz` per sim second (and at most
    `max_wall_hz` per wall second; None = no wall limit), location fixes at FIX_RATE_HZ; STATUSTEXTs as
    they are sent. Message times are
    the vehicles' clock: the Unix time the feed started at plus the sim time since then. A sink that raises
    is logged once and dropped: the view never stops the simulation."""

    def __init__(self, server: SwarmServer, sink: LiveSink, rate_hz: float = LIVE_RATE_HZ,
                 max_wall_hz: float | None = MAX_WALL_HZ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"live view rate must be > 0 Hz, got {rate_hz}")
        world = server.swarm.world
        self.server, self.sink = server, sink
        self.every_ticks = max(1, round(world.physics_hz / rate_hz))
        self.fix_every_ticks = max(self.every_ticks, round(world.physics_hz / FIX_RATE_HZ))
        self.min_wall_s = 0.0 if max_wall_hz is None else 1.0 / max_wall_hz
        self.boot_ns = time.time_ns() - int(round(server.swarm.time_s * 1e9))
        self.sysids = [server.sysid(i) for i in range(server.swarm.n)]
        self.publishes = 0
        self.failed = False
        self._next_tick = self._next_fix_tick = server.stats.ticks
        self._next_wall_s = 0.0
        for sysid, ep in zip(self.sysids, server.endpoints, strict=True):
            ep.on_statustext = partial(self._statustext, sysid)
        sink.add_scene(self.now_ns(), [o.as_dict() for o in world.scenario.obstacles], [])
        self.publish()                     # every topic exists (is advertised) before the loop starts

    def now_ns(self) -> int:
        return self.boot_ns + int(round(self.server.swarm.time_s * 1e9))

    def _fail(self) -> None:
        log.exception("live view failed; the simulation goes on without it")
        self.failed = True

    def _statustext(self, sysid: int, severity: int, text: str) -> None:
        if self.failed:
            return
        try:
            self.sink.add_statustext(sysid, self.now_ns(), severity, text)
        except Exception:
            self._fail()

    def publish(self) -> bool:
        """Called by the server loop after every tick: returns at once unless a publish is due. True if it
        published."""
        ticks = self.server.stats.ticks
        if ticks < self._next_tick or self.failed:
            return False
        wall = time.perf_counter()
        if wall < self._next_wall_s:
            return False
        self._next_tick = ticks + self.every_ticks
        self._next_wall_s = wall + self.min_wall_s
        world = self.server.swarm.world
        home = world.scenario.home
        pos, quat = world.state.pos_m, world.state.quat
        fixes = None
        if ticks >= self._next_fix_tick:
            self._next_fix_tick = ticks + self.fix_every_ticks
            fixes = local_enu_to_global(pos, home.lat_deg, home.lon_deg, home.alt_m).tolist()
        t = self.now_ns()
        try:
            for i, sysid in enumerate(self.sysids):
                self.sink.add_pose(sysid, t, pos[i].tolist(), quat[i].tolist())
                if fixes is not None:
                    self.sink.add_fix(sysid, t, *fixes[i])
        except Exception:
            self._fail()
            return False
        self.publishes += 1
        return True
