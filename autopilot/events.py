"""What a vehicle's mode logic tells the outside world: status texts and state changes.

`VehicleAutopilot.events` queues these; the MAVLink endpoint drains them into STATUSTEXT, HEARTBEAT,
MISSION_CURRENT and MISSION_ITEM_REACHED. In-process users may ignore them (the queue is bounded).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True)
class StatusText:
    severity: Severity
    text: str


@dataclass(frozen=True)
class ModeChanged:
    """The flight mode changed (the endpoint sends a HEARTBEAT at once)."""


@dataclass(frozen=True)
class ArmingChanged:
    """The vehicle armed or disarmed (the endpoint sends a HEARTBEAT at once)."""


@dataclass(frozen=True)
class MissionCurrent:
    """Mission item `seq` became the current one."""

    seq: int


@dataclass(frozen=True)
class MissionItemReached:
    seq: int


Event = StatusText | ModeChanged | ArmingChanged | MissionCurrent | MissionItemReached
