"""The MISSION_* protocol of one vehicle: upload (MISSION_REQUEST_INT per item, re-requests after
1 s, cancel after 8 s), download, clear, set current; missions, fences and rally points.
Timeouts run on the sim clock.

One upload per mission type at a time, owned by the (sysid, compid) whose MISSION_COUNT started it, as in
ArduPilot's MissionItemProtocol (libraries/GCS_MAVLink/MissionItemProtocol.cpp) until the upload finishes,
fails or times out:
- a MISSION_COUNT from anyone else gets MISSION_ACK MAV_MISSION_DENIED and changes nothing (from the owner it
  restarts the upload);
- an item from anyone else gets MAV_MISSION_INVALID_SEQUENCE if it is not the item expected next, else
  MAV_MISSION_DENIED (ArduPilot checks the sequence first), and changes nothing;
- MISSION_REQUEST_LIST and MISSION_REQUEST_INT of that type get MAV_MISSION_DENIED, and so does the float
  MISSION_REQUEST here (ArduPilot serves that one); MISSION_CLEAR_ALL gets MAV_MISSION_ERROR;
- an item of a type with no upload running gets MAV_MISSION_ERROR.
The owner's own out-of-order item gets the expected one requested again (ArduPilot answers
MAV_MISSION_INVALID_SEQUENCE and goes on waiting: both leave the upload running)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.events import Severity
from autopilot.mission import MissionItem
from autopilot.modes import VehicleAutopilot
from autopilot.params import ParamError
from frames import global_to_local_enu, local_enu_to_global, ned_to_enu

REREQUEST_S = 1.0
CANCEL_S = 8.0
MAX_ITEMS = 700
GLOBAL_FRAMES = {mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT}
RELATIVE_FRAMES = {mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                   mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
LOCAL_FRAMES = {mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED}
# ArduPilot's item checks (AP_Mission::sanity_check_params, mavlink_int_to_mission_cmd): commands whose x, y, z are
# a position, commands whose param4 (yaw) may be NaN, and the largest |altitude| it stores (LOCATION_ALT_MAX_M).
POSITION_COMMANDS = {mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LOITER_TURNS,
                     mav.MAV_CMD_NAV_LOITER_TIME, mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_TAKEOFF,
                     mav.MAV_CMD_NAV_SPLINE_WAYPOINT, mav.MAV_CMD_DO_SET_HOME, mav.MAV_CMD_DO_SET_ROI,
                     mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                     mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
                     mav.MAV_CMD_NAV_RALLY_POINT}
NAN_YAW_COMMANDS = {mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_TAKEOFF}
LOCATION_ALT_MAX_M = 83_000.0
ITEM_FIELDS = {mav.MAV_MISSION_INVALID_PARAM1: "param1", mav.MAV_MISSION_INVALID_PARAM2: "param2",
               mav.MAV_MISSION_INVALID_PARAM3: "param3", mav.MAV_MISSION_INVALID_PARAM4: "param4",
               mav.MAV_MISSION_INVALID_PARAM5_X: "x (latitude)", mav.MAV_MISSION_INVALID_PARAM6_Y: "y (longitude)",
               mav.MAV_MISSION_INVALID_PARAM7: "z (altitude)"}


def item_result(msg, is_int: bool, mission_type: int = mav.MAV_MISSION_TYPE_MISSION) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_INVALID_* code ArduPilot answers for this MISSION_ITEM(_INT):
    an infinite param (NaN too, except a waypoint's, takeoff's or landing's yaw), a latitude beyond +-90 deg, a
    longitude beyond +-180 deg, or an altitude that is NaN or 83 km or more from its datum."""
    if mission_type == mav.MAV_MISSION_TYPE_MISSION:
        for k, v in enumerate((msg.param1, msg.param2, msg.param3, msg.param4)):
            if math.isinf(v) or (math.isnan(v) and not (k == 3 and msg.command in NAN_YAW_COMMANDS)):
                return mav.MAV_MISSION_INVALID_PARAM1 + k
    if msg.command not in POSITION_COMMANDS:
        return mav.MAV_MISSION_ACCEPTED
    if msg.frame in LOCAL_FRAMES:                # metres (x 1e4 in MISSION_ITEM_INT, always in range)
        limits = (math.inf, math.inf) if is_int else ((2**31 - 1) / 1e4, (2**31 - 1) / 1e4)
        scale = 1e4 if is_int else 1.0
    else:
        limits, scale = (90.0, 180.0), 1e7 if is_int else 1.0
    for value, limit, code in ((msg.x, limits[0], mav.MAV_MISSION_INVALID_PARAM5_X),
                               (msg.y, limits[1], mav.MAV_MISSION_INVALID_PARAM6_Y)):
        v = value / scale
        if not (math.isfinite(v) and abs(v) <= limit):
            return code
    if not (math.isfinite(msg.z) and abs(msg.z) < LOCATION_ALT_MAX_M):
        return mav.MAV_MISSION_INVALID_PARAM7
    return mav.MAV_MISSION_ACCEPTED


@dataclass
class StoredItem:
    """A mission item as it came over the wire (x, y in degE7 for global frames), for download."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float


@dataclass
class Upload:
    """An upload in progress: what was announced by MISSION_COUNT and what has arrived."""

    mission_type: int
    count: int
    peer: tuple[int, int]
    items: list[StoredItem | None] = field(default_factory=list)
    last_progress_s: float = 0.0   # when the last expected item arrived (or the upload began)
    last_sent_s: float = 0.0       # when we last sent a MISSION_REQUEST_INT
    next_seq: int = 0


class MissionService:
    """Missions, fences and rally points of one vehicle over the MAVLink mission protocol."""

    def __init__(self, m: mav.MAVLink, ap: VehicleAutopilot, origin: tuple[float, float, float], say) -> None:
        self.m, self.ap, self.origin, self.say = m, ap, origin, say
        self.stored: dict[int, list[StoredItem]] = {mav.MAV_MISSION_TYPE_MISSION: [], mav.MAV_MISSION_TYPE_FENCE: [],
                                                    mav.MAV_MISSION_TYPE_RALLY: []}
        self.uploads: dict[int, Upload] = {}     # mission type -> its upload in progress

    @property
    def upload(self) -> Upload | None:
        """An upload in progress (of any mission type), or None."""
        return next(iter(self.uploads.values()), None)

    # ---- conversions ------------------------------------------------------------------------
    def to_autopilot(self, it: StoredItem) -> MissionItem:
        """The item in the autopilot's local ENU frame. NaN params mean "default/unchanged" in MAVLink (MAVSDK
        sends yaw NaN on every waypoint): the autopilot gets 0, its default; the stored item keeps the NaN."""
        p1, p2, p3, p4 = (float(v) if math.isfinite(v) else 0.0 for v in it.params)
        if it.frame in LOCAL_FRAMES:
            pos = ned_to_enu(np.array([it.x / 1e4, it.y / 1e4, it.z]))
            if it.frame == mav.MAV_FRAME_LOCAL_OFFSET_NED:
                pos = pos + self.ap.home
            enu = (float(pos[0]), float(pos[1]), float(pos[2]))
            return MissionItem(it.command, p1, p2, p3, p4, enu, float(pos[2] - self.ap.home[2]))
        if it.frame in GLOBAL_FRAMES | RELATIVE_FRAMES:
            alt_rel = it.z if it.frame in RELATIVE_FRAMES else it.z - (self.origin[2] + self.ap.home[2])
            if it.x == 0 and it.y == 0:
                return MissionItem(it.command, p1, p2, p3, p4, None, float(alt_rel))
            east, north, _ = global_to_local_enu(it.x / 1e7, it.y / 1e7, 0.0, *self.origin)
            target = (float(east), float(north), float(self.ap.home[2] + alt_rel))
            return MissionItem(it.command, p1, p2, p3, p4, target, float(alt_rel))
        # MAV_FRAME_MISSION (DO_ commands): no position; z may be NaN (MAVSDK's DO_CHANGE_SPEED)
        return MissionItem(it.command, p1, p2, p3, p4, None, float(it.z) if math.isfinite(it.z) else 0.0)

    def home_item(self) -> StoredItem:
        """Item 0 as ArduPilot reports it: home, MAV_FRAME_GLOBAL, altitude AMSL."""
        lat, lon, _ = self._home_global()
        return StoredItem(0, mav.MAV_FRAME_GLOBAL, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, (0.0, 0.0, 0.0, 0.0),
                          int(lat * 1e7), int(lon * 1e7), float(self.origin[2] + self.ap.home[2]))

    def _home_global(self) -> tuple[float, float, float]:
        lat, lon, alt = local_enu_to_global(self.ap.home, *self.origin)
        return float(lat), float(lon), float(alt)

    # ---- messages ---------------------------------------------------------------------------
    def handle(self, msg, now_s: float) -> list[mav.MAVLink_message]:
        """Replies to one MISSION_* message."""
        kind = msg.get_type()
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", mav.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_COUNT":
            return self._start_upload(msg.count, mtype, peer, now_s)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if msg.current in (2, 3) and mtype == mav.MAV_MISSION_TYPE_MISSION:
                return [self._guided_item(msg, kind == "MISSION_ITEM_INT", peer)]
            return self._receive_item(msg, kind == "MISSION_ITEM_INT", peer, now_s)
        if kind in ("MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST") and mtype in self.uploads:
            return [self.m.mission_ack_encode(peer[0], peer[1], mav.MAV_MISSION_DENIED, mtype)]   # mid-upload
        if kind == "MISSION_REQUEST_LIST":
            items = self._download_list(mtype)
            return [self.m.mission_count_encode(peer[0], peer[1], len(items), mtype)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._send_item(msg.seq, mtype, peer, kind == "MISSION_REQUEST_INT")
        if kind == "MISSION_CLEAR_ALL":
            if mtype in self.uploads:
                return [self.m.mission_ack_encode(peer[0], peer[1], mav.MAV_MISSION_ERROR, mtype)]
            self.clear(mtype)
            return [self.m.mission_ack_encode(peer[0], peer[1], mav.MAV_MISSION_ACCEPTED, mtype)]
        if kind == "MISSION_SET_CURRENT":
            ok, why = self.ap.set_mission_current(msg.seq)
            if not ok:
                self.say(Severity.WARNING, why)
            return []
        if kind == "MISSION_ACK":
            return []
        return []

    @staticmethod
    def _stored(msg, is_int: bool) -> StoredItem:
        """The item as received; float MISSION_ITEM x/y scaled like MISSION_ITEM_INT (NaN/inf -> 0)."""
        def scaled(v: float, scale: float) -> int:
            return int(round(v * scale)) if math.isfinite(v) and abs(v * scale) < 2**31 else 0
        if is_int:
            x, y = int(msg.x), int(msg.y)
        elif msg.frame in LOCAL_FRAMES:
            x, y = scaled(msg.x, 1e4), scaled(msg.y, 1e4)
        else:
            x, y = scaled(msg.x, 1e7), scaled(msg.y, 1e7)
        return StoredItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                          (msg.param1, msg.param2, msg.param3, msg.param4), x, y, float(msg.z))

    def _guided_item(self, msg, is_int: bool, peer: tuple[int, int]) -> mav.MAVLink_message:
        """MISSION_ITEM(_INT) with current = 2 is a GUIDED goto, current = 3 an altitude change (MAVProxy's
        `guided` command, older GCSs); answered with MISSION_ACK as ArduPilot does."""
        result = item_result(msg, is_int)
        if result != mav.MAV_MISSION_ACCEPTED:
            return self.m.mission_ack_encode(peer[0], peer[1], result, mav.MAV_MISSION_TYPE_MISSION)
        item = self.to_autopilot(self._stored(msg, is_int))
        if msg.current == 2:
            ok, _ = self.ap.guided_position(item.target(self.ap.pos, self.ap.home)) if \
                np.all(np.isfinite(item.target(self.ap.pos, self.ap.home))) else (False, "")
        else:
            target = np.array(self.ap.t.pos[self.ap.i], dtype=float)
            target[2] = self.ap.home[2] + item.alt_m
            ok, _ = self.ap.guided_position(target) if np.isfinite(target[2]) else (False, "")
        result = mav.MAV_MISSION_ACCEPTED if ok else mav.MAV_MISSION_ERROR
        return self.m.mission_ack_encode(peer[0], peer[1], result, mav.MAV_MISSION_TYPE_MISSION)

    def _download_list(self, mtype: int) -> list[StoredItem]:
        items = self.stored.get(mtype, [])
        if mtype == mav.MAV_MISSION_TYPE_MISSION:
            return [self.home_item(), *items[1:]] if items else [self.home_item()]
        return items

    def _send_item(self, seq: int, mtype: int, peer: tuple[int, int], as_int: bool) -> list:
        items = self._download_list(mtype)
        if not 0 <= seq < len(items):
            return [self.m.mission_ack_encode(peer[0], peer[1], mav.MAV_MISSION_INVALID_SEQUENCE, mtype)]
        it = items[seq]
        current = int(seq == self.ap.mission_seq and mtype == mav.MAV_MISSION_TYPE_MISSION)
        if as_int:
            return [self.m.mission_item_int_encode(peer[0], peer[1], seq, it.frame, it.command, current,
                                                   it.autocontinue, *it.params, it.x, it.y, it.z, mtype)]
        x, y = (it.x / 1e7, it.y / 1e7) if it.frame not in LOCAL_FRAMES else (it.x / 1e4, it.y / 1e4)
        return [self.m.mission_item_encode(peer[0], peer[1], seq, it.frame, it.command, current, it.autocontinue,
                                           *it.params, x, y, it.z, mtype)]

    def _start_upload(self, count: int, mtype: int, peer: tuple[int, int], now_s: float) -> list:
        if mtype not in self.stored:
            return [self.m.mission_ack_encode(peer[0], peer[1], mav.MAV_MISSION_UNSUPPORTED, mtype)]
        running = self.uploads.get(mtype)
        if running is not None:
            if peer != running.peer:       # another GCS mid-upload: refused, the owner's upload goes on
                return [self.m.mission_ack_encode(peer[0], peer[1], mav.MAV_MISSION_DENIED, mtype)]
            del self.uploads[mtype]        # the owner starts again (the count may have changed)
        if count > MAX_ITEMS:
            return [self.m.mission_ack_encode(peer[0], peer[1], mav.MAV_MISSION_NO_SPACE, mtype)]
        if count == 0:
            self.clear(mtype)
            return [self.m.mission_ack_encode(peer[0], peer[1], mav.MAV_MISSION_ACCEPTED, mtype)]
        up = self.uploads[mtype] = Upload(mtype, count, peer, [None] * count, now_s, now_s)
        return [self._request(up, 0)]

    def _request(self, up: Upload, seq: int) -> mav.MAVLink_message:
        return self.m.mission_request_int_encode(up.peer[0], up.peer[1], seq, up.mission_type)

    def _receive_item(self, msg, is_int: bool, peer: tuple[int, int], now_s: float) -> list:
        mtype = getattr(msg, "mission_type", mav.MAV_MISSION_TYPE_MISSION)
        up = self.uploads.get(mtype)
        if up is None:                     # as ArduPilot: no upload of this type is running
            code = mav.MAV_MISSION_ERROR if mtype in self.stored else mav.MAV_MISSION_UNSUPPORTED
            return [self.m.mission_ack_encode(peer[0], peer[1], code, mtype)]
        if peer != up.peer:                # another GCS: refused (ArduPilot checks the sequence first)
            code = mav.MAV_MISSION_INVALID_SEQUENCE if msg.seq != up.next_seq else mav.MAV_MISSION_DENIED
            return [self.m.mission_ack_encode(peer[0], peer[1], code, mtype)]
        if msg.seq != up.next_seq:
            return [self._request(up, up.next_seq)]          # out of order: ask again for the one we need
        result = item_result(msg, is_int, mtype)
        if result != mav.MAV_MISSION_ACCEPTED:           # as ArduPilot: the upload ends; the stored list stays
            del self.uploads[mtype]
            self.say(Severity.WARNING, f"Mission: item {msg.seq}: invalid {ITEM_FIELDS.get(result, 'value')}")
            return [self.m.mission_ack_encode(up.peer[0], up.peer[1], result, mtype)]
        up.items[msg.seq] = self._stored(msg, is_int)
        up.next_seq += 1
        up.last_progress_s = up.last_sent_s = now_s
        if up.next_seq < up.count:
            return [self._request(up, up.next_seq)]
        return [self._finish_upload(up)]

    def _finish_upload(self, up: Upload) -> mav.MAVLink_message:
        del self.uploads[up.mission_type]
        items = [it for it in up.items if it is not None]
        result = mav.MAV_MISSION_ACCEPTED
        if up.mission_type == mav.MAV_MISSION_TYPE_MISSION:
            ok, why = self.ap.set_mission([self.to_autopilot(it) for it in items])
            if not ok:
                self.say(Severity.ERROR, why)
                result = mav.MAV_MISSION_UNSUPPORTED
        elif up.mission_type == mav.MAV_MISSION_TYPE_FENCE:
            result = self._apply_fence(items)
        if result == mav.MAV_MISSION_ACCEPTED:
            self.stored[up.mission_type] = items
        return self.m.mission_ack_encode(up.peer[0], up.peer[1], result, up.mission_type)

    def _apply_fence(self, items: list[StoredItem]) -> int:
        """An inclusion circle sets the circular fence radius (centred on home); a radius FENCE_RADIUS cannot
        take is refused (MAV_MISSION_INVALID_PARAM1) and changes nothing."""
        for it in items:
            if it.command == mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION and it.params[0] > 0:
                try:
                    self.ap.params.set("FENCE_RADIUS", it.params[0])
                except ParamError as exc:
                    self.say(Severity.WARNING, f"Fence: {exc}")
                    return mav.MAV_MISSION_INVALID_PARAM1
                self.ap.params.set("FENCE_TYPE", int(self.ap.params["FENCE_TYPE"]) | 2)
        return mav.MAV_MISSION_ACCEPTED

    def clear(self, mtype: int) -> None:
        """MISSION_CLEAR_ALL of one mission type."""
        self.stored[mtype] = []
        if mtype == mav.MAV_MISSION_TYPE_MISSION:
            self.ap.set_mission([])

    def tick(self, now_s: float) -> list[mav.MAVLink_message]:
        """Re-request a missing item after 1 s; cancel an upload idle for 8 s (each mission type's upload)."""
        out: list[mav.MAVLink_message] = []
        for up in list(self.uploads.values()):
            if now_s - up.last_progress_s > CANCEL_S:
                del self.uploads[up.mission_type]
                self.say(Severity.WARNING, "Mission upload timed out")
                out.append(self.m.mission_ack_encode(up.peer[0], up.peer[1], mav.MAV_MISSION_OPERATION_CANCELLED,
                                                     up.mission_type))
            elif now_s - up.last_sent_s >= REREQUEST_S:
                up.last_sent_s = now_s
                out.append(self._request(up, up.next_seq))
        return out
