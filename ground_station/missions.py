"""Missions on the ground side: QGC WPL 110 files (what MAVProxy's `wp load` and QGC import) and the
MISSION_* upload / download / clear protocol as a client."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from pymavlink import mavutil

from frames.safe_input import utf8_text
from ground_station.link import GCS_COMPID, GCS_SYSID
from ground_station.vehicle import CommandError, Vehicle

mavlink = mavutil.mavlink
WPL_HEADER = "QGC WPL 110"
LOCAL_FRAMES = {mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED}


class MissionFileError(ValueError):
    """A mission file is invalid; names the file, the line and the reason."""

    user_error = True      # swarm_cli prints it as one line, exit 2


@dataclass(frozen=True)
class WireItem:
    """One mission item as MISSION_ITEM_INT carries it (lat/lon in degrees here, converted on send)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: float
    y: float
    z: float

    def x_int(self) -> int:
        return int(round(self.x * (1e4 if self.frame in LOCAL_FRAMES else 1e7)))

    def y_int(self) -> int:
        return int(round(self.y * (1e4 if self.frame in LOCAL_FRAMES else 1e7)))


def read_utf8(path: Path) -> str:
    """The text of a mission file; MissionFileError naming the file and line if it is not UTF-8."""
    return utf8_text(path, MissionFileError)


def load_wpl(path: str | Path) -> list[WireItem]:
    """Parse a QGC WPL 110 file; item 0 is home. Raises MissionFileError naming the line."""
    path = Path(path)
    if not path.is_file():
        raise MissionFileError(f"{path}: file not found")
    lines = read_utf8(path).splitlines()
    if not lines or lines[0].strip() != WPL_HEADER:
        raise MissionFileError(f"{path}:1: first line must be '{WPL_HEADER}'")
    items: list[WireItem] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split()
        if len(fields) != 12:
            raise MissionFileError(f"{path}:{lineno}: expected 12 fields, got {len(fields)}")
        try:
            seq, current, frame, command = (int(f) for f in fields[:4])
            values = [float(f) for f in fields[4:11]]
            autocontinue = int(float(fields[11]))
        except ValueError as exc:
            raise MissionFileError(f"{path}:{lineno}: {exc}") from None
        if seq != len(items):
            raise MissionFileError(f"{path}:{lineno}: index {seq} out of sequence (expected {len(items)})")
        if frame not in mavlink.enums["MAV_FRAME"]:
            raise MissionFileError(f"{path}:{lineno}: unknown frame {frame}")
        if command not in mavlink.enums["MAV_CMD"]:
            raise MissionFileError(f"{path}:{lineno}: unknown command {command}")
        if not all(math.isfinite(v) for v in values[4:]):
            raise MissionFileError(f"{path}:{lineno}: coordinates must be finite")
        lat, lon = values[4], values[5]
        if frame not in LOCAL_FRAMES and (abs(lat) > 90 or abs(lon) > 180):
            raise MissionFileError(f"{path}:{lineno}: latitude/longitude out of range ({lat}, {lon})")
        items.append(WireItem(seq, frame, command, current, autocontinue, tuple(values[:4]),  # type: ignore[arg-type]
                              lat, lon, values[6]))
    if len(items) < 2:
        raise MissionFileError(f"{path}: no mission items after the home line")
    return items


def save_wpl(items: list[WireItem], path: str | Path) -> None:
    rows = [WPL_HEADER]
    for it in items:
        rows.append("\t".join(str(v) for v in (it.seq, it.current, it.frame, it.command, *it.params,
                                               f"{it.x:.8f}", f"{it.y:.8f}", f"{it.z:.6f}", it.autocontinue)))
    Path(path).write_text("\n".join(rows) + "\n")


def _mission_result_name(result: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return entry.name if entry is not None else str(result)


def upload_mission(vehicle: Vehicle, items: list[WireItem], mission_type: int = 0, timeout_s: float = 5.0,
                   count_retry_s: float = 1.0, count_retries: int = 5) -> None:
    """MISSION_COUNT, then answer each MISSION_REQUEST_INT / MISSION_REQUEST until MISSION_ACK.

    On a lossy link: MISSION_COUNT is sent again every `count_retry_s` until the first request comes (as MAVSDK
    does; the vehicle restarts the upload on each); a lost item is re-requested by the vehicle. If the last item
    went out and the vehicle then stops asking for `timeout_s` without an ACK (the ACK was lost), the mission is
    read back and compared, instead of failing an upload that worked."""
    mav, sysid = vehicle.link.mav, vehicle.sysid
    kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
    pending: list = []

    def listener(msg) -> bool:      # only what is addressed to us: a vehicle denies another GCS's upload too
        if msg.get_type() in kinds and getattr(msg, "mission_type", 0) == mission_type and \
                getattr(msg, "target_system", GCS_SYSID) in (0, GCS_SYSID) and \
                getattr(msg, "target_component", GCS_COMPID) in (0, GCS_COMPID):
            pending.append(msg)
            return True
        return False
    link = vehicle.link
    with link.cond:
        link.listeners.append(listener)
    try:
        mav.mission_count_send(sysid, 1, len(items), mission_type)
        counts_sent, requested, sent_last = 1, False, False
        idle_since = time.monotonic()
        while True:
            msg = _next_pending(link, pending, count_retry_s)
            if msg is None:
                if time.monotonic() - idle_since >= timeout_s:
                    if sent_last and _stored_matches(vehicle, items, mission_type):
                        return
                    raise CommandError(f"vehicle {sysid}: mission upload timed out")
                if not requested and counts_sent <= count_retries:
                    mav.mission_count_send(sysid, 1, len(items), mission_type)
                    counts_sent += 1
                continue
            idle_since = time.monotonic()
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                    raise CommandError(f"vehicle {sysid}: mission refused: {_mission_result_name(msg.type)}")
                return
            if not 0 <= msg.seq < len(items):
                raise CommandError(f"vehicle {sysid}: vehicle asked for item {msg.seq} of {len(items)}")
            requested = True
            it = items[msg.seq]
            mav.mission_item_int_send(sysid, 1, it.seq, it.frame, it.command, it.current, it.autocontinue,
                                      *it.params, it.x_int(), it.y_int(), it.z, mission_type)
            sent_last = sent_last or msg.seq == len(items) - 1
    finally:
        with link.cond:
            link.listeners.remove(listener)


def _next_pending(link, pending: list, timeout_s: float):
    """The next message a listener put on `pending`, or None after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    with link.cond:
        while not pending:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            link.cond.wait(remaining)
        return pending.pop(0)


def _stored_matches(vehicle: Vehicle, items: list[WireItem], mission_type: int) -> bool:
    """Does the vehicle hold `items` (item 0 of a mission is the vehicle's home, not compared)?"""
    try:
        stored = download_mission(vehicle, mission_type)
    except CommandError:
        return False
    if len(stored) != len(items):
        return False
    first = 1 if mission_type == mavlink.MAV_MISSION_TYPE_MISSION else 0
    return all((a.frame, a.command, a.x_int(), a.y_int()) == (b.frame, b.command, b.x_int(), b.y_int())
               and abs(a.z - b.z) < 1e-3 for a, b in zip(stored[first:], items[first:], strict=True))


def download_mission(vehicle: Vehicle, mission_type: int = 0, timeout_s: float = 2.0,
                     retries: int = 3) -> list[WireItem]:
    mav, sysid, link = vehicle.link.mav, vehicle.sysid, vehicle.link
    with link.expect(lambda m: m.get_type() == "MISSION_COUNT" and m.mission_type == mission_type) as w:
        for _ in range(retries + 1):
            mav.mission_request_list_send(sysid, 1, mission_type)
            count_msg = w.wait(timeout_s)
            if count_msg is not None:
                break
        else:
            raise CommandError(f"vehicle {sysid}: no MISSION_COUNT")
    items: list[WireItem] = []
    for seq in range(count_msg.count):
        # (cast: mypy cannot infer a lambda with a default argument)
        with link.expect(cast(Callable[[Any], bool],
                              lambda m, s=seq: m.get_type() == "MISSION_ITEM_INT" and m.seq == s)) as w:
            for _ in range(retries + 1):
                mav.mission_request_int_send(sysid, 1, seq, mission_type)
                msg = w.wait(timeout_s)
                if msg is not None:
                    break
            else:
                raise CommandError(f"vehicle {sysid}: mission item {seq} not received")
        scale = 1e4 if msg.frame in LOCAL_FRAMES else 1e7
        items.append(WireItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                              (msg.param1, msg.param2, msg.param3, msg.param4), msg.x / scale, msg.y / scale, msg.z))
    mav.mission_ack_send(sysid, 1, mavlink.MAV_MISSION_ACCEPTED, mission_type)
    return items


def clear_mission(vehicle: Vehicle, mission_type: int = 0, timeout_s: float = 2.0) -> None:
    link = vehicle.link
    with link.expect(lambda m: m.get_type() == "MISSION_ACK" and m.mission_type == mission_type) as w:
        link.mav.mission_clear_all_send(vehicle.sysid, 1, mission_type)
        ack = w.wait(timeout_s)
    if ack is None or ack.type != mavlink.MAV_MISSION_ACCEPTED:
        raise CommandError(f"vehicle {vehicle.sysid}: mission clear not accepted")
