"""`StateTap`: the ground station's `VehicleState` of every vehicle, fed from the frames the vehicle sends.

The tap is one more link on each vehicle endpoint: it sees exactly the frames every socket gets (heartbeats,
streams, STATUSTEXT, replies), parses them with pymavlink and folds them into a `VehicleState` with
`ground_station.state.update_state`, in the sim's own thread, as they are sent. So a wait on it is exact in
sim time (no network delay, no receiver thread to catch up) and it needs no socket, no sysid and no stream
requests of its own: it never resets the GCS failsafe timer, and never changes what the vehicle streams.
"""

from __future__ import annotations

import copy
import threading
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from ground_station.state import VehicleState, update_state

MAX_TEXTS = 1000        # STATUSTEXTs kept per vehicle


@dataclass(frozen=True)
class StatusText:
    sim_time_s: float
    severity: int
    text: str


class _VehicleTap:
    """Stands in the endpoint's `links` list: `send(frame bytes)` is all a link must do."""

    def __init__(self, tap: StateTap, sysid: int) -> None:
        self.tap, self.sysid = tap, sysid
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.state = VehicleState(sysid)
        self.texts: list[StatusText] = []
        self.heartbeats = 0

    def send(self, data: bytes) -> None:
        msgs = self.parser.parse_buffer(data) or []
        if not msgs:
            return
        now_wall = time.monotonic()
        sim_s = self.tap.clock()
        with self.tap.cond:
            for msg in msgs:
                if msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != self.sysid:
                    continue
                update_state(self.state, msg, now_wall)
                kind = msg.get_type()
                if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    self.heartbeats += 1
                elif kind == "STATUSTEXT":
                    self.texts.append(StatusText(sim_s, msg.severity, self.state.statustexts[-1][2]))
                    del self.texts[:-MAX_TEXTS]
            self.tap.cond.notify_all()


class StateTap:
    """One `VehicleState` per vehicle, kept from the vehicles' own outgoing frames (see module doc)."""

    def __init__(self, sysids: list[int], clock) -> None:
        self.clock = clock                         # () -> sim time in seconds
        self.cond = threading.Condition()
        self.vehicles = {sysid: _VehicleTap(self, sysid) for sysid in sysids}

    def link(self, sysid: int) -> _VehicleTap:
        return self.vehicles[sysid]

    def state(self, sysid: int) -> VehicleState:
        """A copy of the vehicle's state now (safe to keep; it does not change under you)."""
        with self.cond:
            return copy.deepcopy(self.vehicles[sysid].state)

    def live_state(self, sysid: int) -> VehicleState:
        """The state itself: read it only under `cond` (as `wait` predicates are)."""
        return self.vehicles[sysid].state

    def texts(self, sysid: int) -> list[StatusText]:
        with self.cond:
            return list(self.vehicles[sysid].texts)

    def heartbeats(self, sysid: int) -> int:
        return self.vehicles[sysid].heartbeats
