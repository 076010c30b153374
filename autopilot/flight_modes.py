"""ArduCopter's flight modes, one class each: `enter` runs when the mode is selected while flying, `run` at
every mode tick while flying (once any takeoff in progress has finished), as `Mode::init` / `Mode::run` do.

Each `VehicleAutopilot` owns one instance of each, so a mode's own state (RTL's stage, say) lives on it.
Modes fly the vehicle through its primitives (`hold_here`, `goto`, `start_land`, ...), which write its row of
the cascade's `Targets`.
"""

from __future__ import annotations

from enum import Enum
from typing import TYPE_CHECKING

import numpy as np

from autopilot import mission as m
from autopilot.control import YAW_ANGLE, YAW_RATE
from autopilot.events import MissionCurrent, MissionItemReached, Severity
from autopilot.guided import GuidedKind

if TYPE_CHECKING:
    from autopilot.modes import VehicleAutopilot


class Phase(Enum):
    """Sub-state of the current mode."""

    NONE = "none"
    TAKEOFF = "takeoff"                  # climbing to the takeoff altitude (GUIDED-like modes and AUTO)
    ITEM = "item"                        # AUTO: flying mission item `mission_seq`
    LAND_APPROACH = "land_approach"      # AUTO: NAV_LAND with a position, flying over the landing point
    ITEM_LAND = "item_land"              # AUTO: NAV_LAND descending
    ITEM_RTL = "item_rtl"                # AUTO: NAV_RETURN_TO_LAUNCH
    MISSION_DONE = "mission_done"        # AUTO: past the last item, holding


class RtlStage(Enum):
    CLIMB = "climb"
    RETURN = "return"
    FINAL = "final"                      # descending to RTL_ALT_FINAL, then loitering
    LAND = "land"


class FlightMode:
    """Default: stop and hold position (the position-holding modes without pilot input)."""

    def enter(self, v: VehicleAutopilot) -> None:
        v.guided_kind = GuidedKind.HOLD
        v.hold_here()

    def run(self, v: VehicleAutopilot) -> None:
        return None


class HoldMode(FlightMode):
    """STABILIZE, ALT_HOLD, LOITER, POSHOLD and BRAKE: no pilot sticks in SITL, so each holds position."""


_TIMED_OUT_KINDS = (GuidedKind.VELOCITY, GuidedKind.ACCELERATION)     # what GUID_TIMEOUT stops
_BRAKE, _POSITION_VEL = GuidedKind.BRAKE, GuidedKind.POSITION_VEL


class GuidedMode(FlightMode):
    """GUID_TIMEOUT as ArduCopter's ModeGuided: a velocity or acceleration target not renewed in time brakes to zero
    velocity at the current heading (a yaw rate stops too); a position target's velocity feed-forward drops to zero
    and the position stays (posvelaccel_control_run); a position alone never times out."""

    def run(self, v: VehicleAutopilot) -> None:
        kind = v.guided_kind
        if kind in _TIMED_OUT_KINDS and v.time_s - v.guided_last_s > v.params.values["GUID_TIMEOUT"]:
            v.guided_kind = GuidedKind.BRAKE
            v.brake_targets()
        elif kind is _POSITION_VEL and v.time_s - v.guided_last_s > v.params.values["GUID_TIMEOUT"]:
            v.guided_kind = GuidedKind.POSITION
            v.t.vel[v.i] = 0.0
            v.t.acc[v.i] = 0.0
            if v.t.yaw_mode[v.i] == YAW_RATE:
                v.t.yaw_mode[v.i], v.t.yaw[v.i] = YAW_ANGLE, v.yaw
        elif kind is _BRAKE and np.linalg.norm(v.vel) < 0.1:
            v.guided_kind = GuidedKind.HOLD
            v.hold_here()


class LandMode(FlightMode):
    def enter(self, v: VehicleAutopilot) -> None:
        v.start_land()


class RtlMode(FlightMode):
    """Climb to RTL_ALT, return over home, then land (or descend to RTL_ALT_FINAL and loiter)."""

    def __init__(self) -> None:
        self.stage = RtlStage.CLIMB
        self.alt_m = 0.0

    def enter(self, v: VehicleAutopilot) -> None:
        if not v.flying:
            return
        p = v.params
        rtl_alt = v.home[2] + p["RTL_ALT"] / 100.0
        self.alt_m = max(rtl_alt, v.pos[2]) if p["RTL_ALT"] > 0 else v.pos[2]
        self.stage = RtlStage.CLIMB
        sp = v.stopping_point()
        v.set_position_target(np.array([sp[0], sp[1], self.alt_m]))

    def run(self, v: VehicleAutopilot) -> None:
        if self.stage == RtlStage.CLIMB and v.pos[2] >= self.alt_m - 0.2:
            self.stage = RtlStage.RETURN
            rtl_speed = v.params["RTL_SPEED"] / 100.0
            v.goto(np.array([v.home[0], v.home[1], self.alt_m]))
            v.speed_limits(xy_m_s=rtl_speed if rtl_speed > 0 else None)
        elif self.stage == RtlStage.RETURN and np.linalg.norm(v.pos[:2] - v.home[:2]) < 0.3 and \
                np.linalg.norm(v.vel[:2]) < 0.3:
            final = v.params["RTL_ALT_FINAL"] / 100.0
            if final > 0:
                self.stage = RtlStage.FINAL
                v.t.pos[v.i, 2] = v.home[2] + final
            else:
                self.stage = RtlStage.LAND
                v.start_land()
                v.t.pos[v.i, :2] = v.home[:2]


class AutoMode(FlightMode):
    """The mission executor: items from `v.mission`, current one `v.mission_seq` (item 0 is home)."""

    def __init__(self, rtl: RtlMode) -> None:
        self.rtl = rtl                   # NAV_RETURN_TO_LAUNCH flies RTL's stages
        self.item_started_s: float | None = None

    def enter(self, v: VehicleAutopilot) -> None:
        self.start_item(v, max(v.mission_seq, 1))

    def start_item(self, v: VehicleAutopilot, seq: int) -> None:
        while True:
            if seq >= len(v.mission):
                v.say(Severity.INFO, "Mission complete")
                v.phase = Phase.MISSION_DONE
                if v.flying:
                    v.hold_here()
                return
            item = v.mission[seq]
            v.mission_seq = seq
            v.events.append(MissionCurrent(seq))
            if item.command == m.DO_CHANGE_SPEED:
                v.change_speed(item.param2)
                v.events.append(MissionItemReached(seq))
                seq += 1
                continue
            break
        self.item_started_s = None
        v.phase = Phase.ITEM
        v.say(Severity.INFO, f"Mission: {seq} {command_name(item.command)}")
        if item.command == m.NAV_TAKEOFF:
            if v.landed or v.taking_off:
                v.start_takeoff(max(item.alt_m, 0.5))
            else:
                v.goto(np.array([v.pos[0], v.pos[1], v.home[2] + item.alt_m]))
        elif item.command in (m.NAV_WAYPOINT, m.NAV_LOITER_TIME, m.NAV_LOITER_UNLIM):
            v.goto(item.target(v.pos, v.home))
        elif item.command == m.NAV_LAND:
            if item.pos_enu is not None:
                target = item.target(v.pos, v.home)
                v.goto(np.array([target[0], target[1], v.pos[2]]))
                v.phase = Phase.LAND_APPROACH
            else:
                v.start_land()
                v.phase = Phase.ITEM_LAND
        elif item.command == m.NAV_RETURN_TO_LAUNCH:
            self.rtl.enter(v)
            v.phase = Phase.ITEM_RTL

    def run(self, v: VehicleAutopilot) -> None:
        if v.phase == Phase.MISSION_DONE or not v.mission:
            return
        seq = v.mission_seq
        item = v.mission[seq]
        target = v.t.pos[v.i]
        if item.command == m.NAV_TAKEOFF:
            if v.phase != Phase.TAKEOFF and not v.taking_off and abs(v.pos[2] - target[2]) < 0.2:
                self.item_done(v, seq)
            return
        if item.command == m.NAV_LAND:
            if v.phase == Phase.LAND_APPROACH and np.linalg.norm(v.pos[:2] - target[:2]) < 0.2:
                v.start_land()
                v.phase = Phase.ITEM_LAND
            return   # completion comes from the land detector
        if item.command == m.NAV_RETURN_TO_LAUNCH:
            self.rtl.run(v)
            return
        radius = item.param2 if item.command == m.NAV_WAYPOINT and item.param2 > 0 else \
            v.params["WPNAV_RADIUS"] / 100.0
        if self.item_started_s is None:
            if np.linalg.norm(v.pos - target) <= radius:
                self.item_started_s = v.time_s
                if item.command == m.NAV_WAYPOINT:
                    v.events.append(MissionItemReached(seq))
            return
        if item.command == m.NAV_LOITER_UNLIM:
            return
        hold = item.param1 if item.command in (m.NAV_WAYPOINT, m.NAV_LOITER_TIME) else 0.0
        if v.time_s - self.item_started_s >= hold:
            if item.command == m.NAV_WAYPOINT:
                self.start_item(v, seq + 1)
            else:
                self.item_done(v, seq)

    def item_done(self, v: VehicleAutopilot, seq: int) -> None:
        v.events.append(MissionItemReached(seq))
        self.start_item(v, seq + 1)


def command_name(command: int) -> str:
    return {m.NAV_WAYPOINT: "WAYPOINT", m.NAV_LOITER_UNLIM: "LOITER_UNLIM", m.NAV_LOITER_TIME: "LOITER_TIME",
            m.NAV_RETURN_TO_LAUNCH: "RTL", m.NAV_LAND: "LAND", m.NAV_TAKEOFF: "TAKEOFF",
            m.DO_CHANGE_SPEED: "CHANGE_SPEED"}.get(command, str(command))

