"""`SwarmSim`: a swarm-sitl simulator in a background thread, for testing code against it.

    with SwarmSim(vehicles=3, scenario="room", params={"FS_GCS_ENABLE": 1}) as sim:
        conn = mavutil.mavlink_connection(sim.vehicle(1).pymavlink)     # tcp:127.0.0.1:<bound port>
        ...
        sim.wait(lambda s: s.mode == "LAND", timeout_sim_s=3, sysid=1)

Every socket is bound by the simulator itself (free ports, picked by the kernel) and read back, so
two sims, two pytest-xdist workers or a `swarm sim` on the default ports never collide. Vehicles push to
no UDP port unless asked (`udp_out`); clients reach them on their own TCP or UDP sockets.

Pacing: pace "wall" runs at `speedup` (sim seconds per wall second; 0 = as fast as it goes); pace "client"
starts paused and sim time moves only in `run_for()` and `wait()`, so nothing times out while the test
thinks. Either way `pause()`, `resume()` and `run_for()` work, and every timer (failsafes, GUID_TIMEOUT,
DISARM_DELAY, telemetry rates) runs on sim time.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sitl_runner.startup import CompileReporter, quiet_import_pybullet

quiet_import_pybullet()         # before sitl loads it: no `pybullet build time` banner in test output

from ground_station.state import VehicleState  # noqa: E402
from sitl.world import MAX_VEHICLES  # noqa: E402
from sitl_runner.server import SimConfig, SwarmServer  # noqa: E402
from swarm_testing.tap import StateTap, StatusText  # noqa: E402

WAIT_STEP_SIM_S = 0.02          # a paused sim is advanced this much between checks of a wait() predicate
# A running sim whose clock stands still this long (wall), compiling nothing, has failed. Not a deadline: a busy
# machine slows the clock but does not stop it, and numba compiles (a cold cache) count as signs of life.
STALL_WALL_S = 120.0


class SimError(RuntimeError):
    """The simulator stopped (it crashed or was stopped) or its clock stands still."""


class WaitTimeout(AssertionError):
    """`SwarmSim.wait`: the condition did not hold within its sim-time timeout (a test failure)."""


@dataclass(frozen=True)
class VehicleInfo:
    """How to reach one vehicle; every port is bound by the sim."""

    sysid: int
    host: str
    tcp_port: int
    udp_port: int

    @property
    def pymavlink(self) -> str:
        """`mavutil.mavlink_connection(...)` over TCP (the vehicle's TCP server, like ArduPilot's 5760)."""
        return f"tcp:{self.host}:{self.tcp_port}"

    @property
    def pymavlink_udp(self) -> str:
        """Over UDP to the vehicle's own socket; the vehicle answers whoever sent to it, so send first
        (a GCS heartbeat does)."""
        return f"udpout:{self.host}:{self.udp_port}"

    @property
    def mavsdk(self) -> str:
        """`Mavsdk.add_any_connection(...)` (MAVSDK 2 and later spell TCP client links tcpout://)."""
        return f"tcpout://{self.host}:{self.tcp_port}"

    @property
    def mavsdk_udp(self) -> str:
        return f"udpout://{self.host}:{self.udp_port}"

    @property
    def mavproxy(self) -> str:
        """MAVProxy's `--master=` value."""
        return f"tcp:{self.host}:{self.tcp_port}"


def _param_values(params: Mapping | None, sysids: list[int]) -> dict[int, dict[str, float]]:
    """{NAME: value} for every vehicle, or {sysid: {NAME: value}} per vehicle."""
    if not params:
        return {}
    if all(isinstance(k, str) for k in params):
        return {s: dict(params) for s in sysids}
    if all(isinstance(k, int) and not isinstance(k, bool) for k in params):
        unknown = sorted(set(params) - set(sysids))
        if unknown:
            raise ValueError(f"params: no vehicle with sysid {unknown[0]} (sysids {sysids[0]}..{sysids[-1]})")
        for k, v in params.items():
            if not isinstance(v, Mapping):
                raise ValueError(f"params[{k}] must map parameter names to values, got {v!r}")
        return {k: dict(v) for k, v in params.items()}
    raise ValueError("params must map NAME -> value (every vehicle) or sysid -> {NAME: value}")


class SwarmSim:
    """A simulator with `vehicles` MAVLink vehicles, running in a daemon thread until `stop()`."""

    def __init__(self, vehicles: int = 1, scenario: str = "empty", frame: str = "crazyflie2x", seed: int = 0,
                 params: Mapping | None = None, speedup: float = 1.0, pace: str = "wall", *,
                 sysid_base: int = 1, udp_out: Iterable[tuple[str, int] | int] = (), sensors: str | None = None,
                 signing_key: bytes | None = None, physics_hz: float = 240.0,
                 ready_timeout_wall_s: float | None = None) -> None:
        """Builds the sim (compiling its numba kernels here if the cache is cold) and starts its loop; returns once
        every vehicle has sent a HEARTBEAT. `ready_timeout_wall_s` None (the default): no wall deadline, only
        STALL_WALL_S without a sign of life fails (SimError); a number adds that deadline."""
        if not 1 <= vehicles <= MAX_VEHICLES:
            raise ValueError(f"vehicles must be 1..{MAX_VEHICLES}, got {vehicles}")
        if speedup < 0:
            raise ValueError(f"speedup must be >= 0, got {speedup}")
        sysids = list(range(sysid_base, sysid_base + vehicles))
        outs = [("127.0.0.1", o) if isinstance(o, int) else (str(o[0]), int(o[1])) for o in udp_out]
        cfg = SimConfig(vehicles=vehicles, scenario=scenario, model=frame, seed=seed, speedup=speedup, outs=outs,
                        sysid_base=sysid_base, param_dir=None, udp_base=0, tcp_base=0, signing_key=signing_key,
                        physics_hz=physics_hz, sensor_preset=sensors, pace=pace,
                        param_values=_param_values(params, sysids))
        self.compiles = CompileReporter()          # numba compiles in this sim's threads: signs of life, not a stall
        self.compiles.__enter__()
        try:
            self.server = SwarmServer(cfg)
        except BaseException:
            self.compiles.finish()
            raise
        self.sysids = sysids
        self.vehicles = [VehicleInfo(p.sysid, p.host, p.tcp_port, p.udp_port) for p in self.server.ports()]
        self.tap = StateTap(sysids, lambda: self.server.time_s)
        for ep in self.server.endpoints:
            ep.links.append(self.tap.link(ep.sysid))
        self.error: BaseException | None = None
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="swarm-sim", daemon=True)
        self._thread.start()
        try:
            self._wait_ready(ready_timeout_wall_s)
        except BaseException:
            self.stop()
            raise

    def _run(self) -> None:
        try:
            self.server.run(install_signals=False)
        except BaseException as exc:       # kept for the test thread, which raises SimError with it
            self.error = exc
        finally:
            with self.tap.cond:
                self.tap.cond.notify_all()

    def _wait_ready(self, timeout_wall_s: float | None) -> None:
        """The loop runs and every vehicle has sent its first HEARTBEAT; unless paused, the first tick has run
        too (numba compiles there on a cold cache, which can take minutes on a loaded machine: it belongs to
        start-up, not to the test's first wait). Fails only if the loop died, or stood still (no tick, no compile)
        for STALL_WALL_S, or after `timeout_wall_s` if one is given."""
        t0 = time.monotonic()
        last_ticks, last_change = -1, t0
        with self.tap.cond:
            while not (all(self.tap.heartbeats(s) for s in self.sysids)
                       and (self.server.paused or self.server.stats.ticks > 0)):
                self._raise_if_dead()
                now = time.monotonic()
                if self.server.stats.ticks != last_ticks:
                    last_ticks, last_change = self.server.stats.ticks, now
                quiet_s = now - max(last_change, self.compiles.last_activity)
                if quiet_s > STALL_WALL_S and not self.compiles.compiling:
                    raise SimError(f"the sim was not ready (first HEARTBEAT and tick): its loop stood still for "
                                   f"{STALL_WALL_S:.0f} wall s, at tick {last_ticks}")
                if timeout_wall_s is not None and now - t0 > timeout_wall_s:
                    raise SimError(f"the sim was not ready (first HEARTBEAT and tick) within {timeout_wall_s} wall s")
                self.tap.cond.wait(0.1)

    # ---- what a test reads ------------------------------------------------------------------------
    def vehicle(self, sysid: int) -> VehicleInfo:
        for v in self.vehicles:
            if v.sysid == sysid:
                return v
        raise KeyError(f"no vehicle with sysid {sysid} (sysids {self.sysids})")

    @property
    def sim_time_s(self) -> float:
        return self.server.time_s

    @property
    def paused(self) -> bool:
        return self.server.paused

    def state(self, sysid: int) -> VehicleState:
        """What a ground station knows of the vehicle now (a copy)."""
        self.vehicle(sysid)
        return self.tap.state(sysid)

    def states(self) -> dict[int, VehicleState]:
        return {s: self.tap.state(s) for s in self.sysids}

    def statustexts(self, sysid: int) -> list[StatusText]:
        """Every STATUSTEXT the vehicle sent, with the sim time it was sent at."""
        self.vehicle(sysid)
        return self.tap.texts(sysid)

    def write_ports_file(self, path: str | Path) -> Path:
        """The port table as `swarm sim --ports-file` writes it (for `swarm fly --ports-file`, other tools)."""
        return self.server.write_ports_file(path)

    # ---- pacing -------------------------------------------------------------------------------------
    def pause(self) -> float:
        """Freeze sim time (the sockets are still served); returns the sim time."""
        self._raise_if_dead()
        return self.server.pause()

    def resume(self) -> None:
        self._raise_if_dead()
        self.server.resume()

    def run_for(self, sim_s: float, timeout_wall_s: float | None = None) -> float:
        """Advance `sim_s` of sim time and return the sim time: exactly, if paused (pace "client"), and
        the sim stays paused; if running, this waits for that much sim time to pass."""
        self._raise_if_dead()
        t = self.server.run_for(sim_s, timeout_wall_s)
        self._raise_if_dead()
        return t

    # ---- waiting on the vehicles ------------------------------------------------------------------------
    def wait(self, predicate: Callable[[VehicleState], Any], timeout_sim_s: float, sysid: int | None = None,
             what: str | None = None) -> Any:
        """Until `predicate(state)` holds for vehicle `sysid` (or for every vehicle when None), at most
        `timeout_sim_s` seconds of sim time; returns that state (a dict of them for every vehicle).

        A paused sim is advanced by the wait itself, in WAIT_STEP_SIM_S steps. Raises WaitTimeout (an
        AssertionError) with every vehicle's state, or SimError if the sim stopped or its clock stands still."""
        sysids = [self.vehicle(sysid).sysid] if sysid is not None else list(self.sysids)
        self._raise_if_dead()
        deadline = self.server.time_s + timeout_sim_s
        last_t, last_change = self.server.time_s, time.monotonic()
        while True:
            with self.tap.cond:
                now = self.server.time_s
                held = self._holds(predicate, sysids)
                if held is not None:
                    return held[sysid] if sysid is not None else held
                if now >= deadline - 1e-9:
                    raise WaitTimeout(self._timeout_message(predicate, what, timeout_sim_s, sysids))
                self._raise_if_dead()
                if not self.server.paused:
                    self.tap.cond.wait(0.1)         # every frame a vehicle sends notifies
            if self.server.paused:
                self.run_for(min(WAIT_STEP_SIM_S, max(deadline - now, 1.0 / self.server.cfg.physics_hz)))
                last_change = time.monotonic()
            elif now != last_t or self.compiles.compiling:
                last_t, last_change = now, time.monotonic()
            elif time.monotonic() - max(last_change, self.compiles.last_activity) > STALL_WALL_S:
                raise SimError(f"sim time stood still at {now:.3f} s for {STALL_WALL_S:.0f} wall s")

    def _holds(self, predicate: Callable[[VehicleState], Any], sysids: list[int]) -> dict | None:
        """(Under the tap's lock) copies of the states if the predicate holds for all of them."""
        for s in sysids:
            if not predicate(self.tap.live_state(s)):
                return None
        return {s: self.tap.state(s) for s in sysids}

    def _timeout_message(self, predicate, what: str | None, timeout_sim_s: float, sysids: list[int]) -> str:
        name = what or getattr(predicate, "__name__", "condition")
        lines = [f"{name} did not hold within {timeout_sim_s:g} s of sim time "
                 f"(at {self.server.time_s:.2f} s) for vehicle(s) {sysids}:"]
        for s in self.sysids:
            st = self.tap.live_state(s)
            texts = "; ".join(t for _w, _sev, t in st.statustexts[-3:])
            lines.append(f"  vehicle {s}: mode {st.mode}, armed {st.armed}, {st.landed_state}, "
                         f"pos ENU {[round(float(x), 2) for x in st.pos_enu_m]}, last texts: {texts or '-'}")
        return "\n".join(lines)

    def _raise_if_dead(self) -> None:
        if self.error is not None:
            raise SimError(f"the sim loop failed: {self.error!r}") from self.error
        if self._stopped:
            raise SimError("the sim was stopped")
        if not self._thread.is_alive():
            raise SimError("the sim loop is not running")

    # ---- life cycle ------------------------------------------------------------------------------------
    def summary(self) -> str:
        """One paragraph for a test report: clock, loop statistics, each vehicle's last known state."""
        st = self.server.stats
        lines = [f"swarm sim: {len(self.sysids)} vehicle(s), sim time {self.server.time_s:.2f} s, "
                 f"{st.ticks} ticks, deadline misses {st.deadline_misses}, collisions {self.server.collisions}"]
        for s in self.sysids:
            v, state = self.vehicle(s), self.tap.state(s)
            lines.append(f"  vehicle {s} ({v.pymavlink}, {v.pymavlink_udp}): mode {state.mode}, armed "
                         f"{state.armed}, {state.landed_state}, pos ENU "
                         f"{[round(float(x), 2) for x in state.pos_enu_m]}")
        return "\n".join(lines)

    def stop(self) -> None:
        """Stop the loop and close every socket (safe to call twice)."""
        if self._stopped:
            return
        self._stopped = True
        self.server.stop()
        self._thread.join(10.0)
        self.server.close()
        self.compiles.finish()

    def __enter__(self) -> SwarmSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
