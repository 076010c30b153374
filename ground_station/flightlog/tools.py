"""Flight-log tools: summary (``info``), tlog export, plots, and ``main(argv)`` for a CLI
(subcommands ``info LOG``, ``recover LOG OUT``, ``tlog LOG OUT``, ``plot LOG OUT``)."""

from __future__ import annotations

import bisect
import json
import math
import re
import struct
import time
from array import array
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from . import schemas as S
from .reader import FlightLog, LogError, LogMessage

_VEHICLE_RE = re.compile(r"^/vehicle(\d+)/")
_RAW_RE = re.compile(r"^/vehicle(\d+)/mavlink/(in|out)$")
_POSE_RE = re.compile(r"^/vehicle(\d+)/pose$")
_STATE_RE = re.compile(r"^/vehicle(\d+)/state$")
_LPN_RE = re.compile(r"^/vehicle(\d+)/local_position_ned$")
LEGEND_MAX_VEHICLES = 16     # the top-down plot names each vehicle up to this many
_SPT_OUT_RE = re.compile(r"^/vehicle(\d+)/out/set_position_target_local_ned$")
_DECODED_RE = re.compile(r"^/vehicle\d+/(out/)?[a-z0-9_]+$")
SEPARATION_BIN_S = 0.1
MAX_JSON_BYTES = 4 * 2**20     # larger JSON records are skipped, not decoded
CLOCK_STEP_NS = 50_000_000     # clock pairs kept at most every 50 ms of log time
EPOCH_NS_MIN = 10**17          # a log time at or past this (1973) is a Unix-epoch stamp, not sim time


def _is_collision_topic(topic: str) -> bool:
    return topic.endswith("/collision") and not _VEHICLE_RE.match(topic)


def _wanted_json(topic: str) -> bool:
    return bool(
        _POSE_RE.match(topic) or _STATE_RE.match(topic) or _LPN_RE.match(topic) or _SPT_OUT_RE.match(topic)
        or topic in ("/log", "/planner/setpoint", "/mission/result", "/scene") or _is_collision_topic(topic)
    )


def _raw_msgid(frame: bytes) -> int | None:
    if len(frame) >= 10 and frame[0] == 0xFD:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5]
    return None


def _ned_to_enu(x: Any, y: Any, z: Any) -> tuple[float, float, float]:
    def f(v: Any) -> float:
        return math.nan if v is None else float(v)

    return f(y), f(x), -f(z)


def _xyz(d: Any) -> tuple[float, float, float] | None:
    if not isinstance(d, dict):
        return None
    return tuple(math.nan if d.get(k) is None else float(d[k]) for k in "xyz")  # type: ignore[return-value]


class _Series:
    """Time-stamped 3-vectors (ns, ENU), stored compactly."""

    def __init__(self) -> None:
        self.t = array("q")
        self.v = array("d")

    def add(self, t: int, v: tuple[float, float, float] | None) -> None:
        if v is not None:
            self.t.append(t)
            self.v.extend(v)

    def __len__(self) -> int:
        return len(self.t)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.t, dtype=np.int64), np.asarray(self.v, dtype=float).reshape(-1, 3)


def _finite_xyz(v: tuple[float, float, float] | None) -> bool:
    return v is not None and all(math.isfinite(c) for c in v)


class _Separation:
    """Minimum pairwise 3-D and horizontal separation, streamed: positions binned to SEPARATION_BIN_S of log
    time (each vehicle's last sample in a bin), one bin held at a time."""

    def __init__(self, start_ns: int) -> None:
        self.start_ns = start_ns
        self.bin_ns = int(SEPARATION_BIN_S * 1e9)
        self.bin: int | None = None
        self.cur: dict[int, tuple[float, float, float]] = {}
        self.best: dict[str, tuple[float, list[int] | None, int | None]] = {
            "3d": (math.inf, None, None), "horizontal": (math.inf, None, None)}

    def add(self, sysid: int, t: int, v: tuple[float, float, float] | None) -> None:
        if not _finite_xyz(v):
            return
        b = (t - self.start_ns) // self.bin_ns
        if self.bin is None or b > self.bin:
            self._close()
            self.bin = b
        elif b < self.bin:      # out of order beyond the reader's merge window: too late for its bin
            return
        self.cur[sysid] = v     # type: ignore[assignment]

    def _close(self) -> None:
        if len(self.cur) >= 2:
            ids = sorted(self.cur)
            xyz = np.array([self.cur[i] for i in ids])
            diff = xyz[:, None, :] - xyz[None, :, :]
            iu = np.triu_indices(len(ids), 1)
            for key, d in (("3d", np.linalg.norm(diff, axis=2)[iu]),
                           ("horizontal", np.linalg.norm(diff[:, :, :2], axis=2)[iu])):
                k = int(np.argmin(d))
                if d[k] < self.best[key][0]:
                    self.best[key] = (float(d[k]), [ids[iu[0][k]], ids[iu[1][k]]], self.bin)
        self.cur = {}

    def result(self, to_s: Callable[[Any], np.ndarray], sources: set[str], clock: str) -> dict[str, Any] | None:
        self._close()
        if self.best["3d"][1] is None:
            return None
        out: dict[str, Any] = {"source": "/".join(sorted(sources)), "bin_s": SEPARATION_BIN_S, "time_clock": clock}
        for key in ("3d", "horizontal"):
            dist, pair, b = self.best[key]
            t_ns = self.start_ns + int(b or 0) * self.bin_ns
            out[f"min_{key}_m"], out[f"min_{key}_pair"] = dist, pair
            out[f"min_{key}_time_s"] = float(to_s(np.array([t_ns]))[0])
        return out


class _LogData:
    """What ``info``, ``texts`` or ``plot`` (``purpose``) need, gathered in one pass over only the topics they
    read: counts and times come from the log's statistics, positions and events from their own topics."""

    def __init__(self, path: str | Path, purpose: str = "plot"):
        self.log = FlightLog(path)
        self.purpose = purpose
        stats = self.log.stats()
        self.clock = self.log.clock
        self.channels: Counter[str] = Counter(stats.topics)
        self.channel_info = {c.topic: c for c in self.log.channels()}
        self.schemas: Counter[str] = Counter()
        for topic, n in stats.topics.items():
            ch = self.channel_info.get(topic)
            self.schemas[(ch.schema_name if ch else "") or "(none)"] += n
        self.mavlink_types = self._mavlink_types()
        self.vehicles: set[int] = {int(m.group(1)) for t in stats.topics if (m := _VEHICLE_RE.match(t))}
        self.start_ns: int | None = stats.start_ns
        self.end_ns: int | None = stats.end_ns
        self.pos: dict[str, dict[int, _Series]] = {k: defaultdict(_Series) for k in ("pose", "state", "lpn")}
        self.vel: dict[str, dict[int, _Series]] = {k: defaultdict(_Series) for k in ("state", "lpn")}
        self.setpoints: dict[str, dict[int, _Series]] = {k: defaultdict(_Series) for k in ("planner", "out")}
        self.collision_events = 0
        self.collision_logs = 0
        self.mission_result: Any = None
        self.scene: Any = None
        self.texts: list[tuple[int, str, dict[str, Any]]] = []     # (log time, topic, record) for texts()
        self.wall_range: list[int] = []                             # [min, max] of records' wall_time_ns
        self.wall_clock: list[tuple[int, int]] = []                 # (log time, wall ns), for sim-clock logs
        # (log time ns, its sim time s) from one vehicle's LOCAL_POSITION_NED time_boot_ms, for wall-clock logs
        self.sim_clock: defaultdict[int | None, list[tuple[int, float]]] = defaultdict(list)
        self._clock_vehicle = self._lpn_clock_vehicle()
        self._clock_last: tuple[int, float] | None = None    # the latest pair, when newer than the last kept
        self.pos_source = self._position_sources()
        self.separation = _Separation(self.start_ns) if purpose == "info" and self.start_ns is not None else None
        self._stx = {s for s in self.vehicles if self.channels.get(f"/vehicle{s}/statustext")}
        self._sample_bin: int | None = None
        self._pending: dict[int, LogMessage] = {}
        for msg in self.log.messages(self._wanted):
            if not self._sampled(msg):
                self._take(msg)
        self._flush_samples()

    def _sampled(self, m: LogMessage) -> bool:
        """For info, hold a vehicle's position message until its separation bin is over: only a bin's last
        sample counts, so the ones it replaces are never decoded."""
        if self.separation is None:
            return False
        veh = _VEHICLE_RE.match(m.topic)
        if not veh:
            return False
        s = int(veh.group(1))
        src = self.pos_source.get(s)
        if src is None or not ((src == "pose" and _POSE_RE.match(m.topic)) or (src == "state" and _STATE_RE.match(
                m.topic)) or (src == "lpn" and _LPN_RE.match(m.topic))):
            return False
        b = (m.log_time_ns - self.separation.start_ns) // self.separation.bin_ns
        if b != self._sample_bin:
            self._flush_samples()
            self._sample_bin = b
        if s == self._clock_vehicle and src == "lpn":
            return False        # the sim clock needs every sample: taken now, in its bin
        self._pending[s] = m
        return True

    def _flush_samples(self) -> None:
        for m in self._pending.values():
            self._take(m)
        self._pending = {}

    def _mavlink_types(self) -> Counter[str]:
        """Frames per MAVLink message name, from the decoded topics' counts; raw frames without a decoded record
        (a ground station decodes its fast streams at most 5 Hz in the log, and frames that did not decode) are
        counted as ``(raw only)``."""
        types: Counter[str] = Counter()
        raw = decoded = 0
        for topic, n in self.channels.items():
            ch = self.channel_info.get(topic)
            if ch is None:
                continue
            if ch.message_encoding == "mavlink":
                raw += n
            elif ch.message_encoding == "json" and _DECODED_RE.match(topic) and ch.schema_name.startswith("mavlink."):
                types[ch.schema_name[len("mavlink."):]] += n
                decoded += n
        if raw > decoded:
            types["(raw only)"] = raw - decoded
        return types

    def _lpn_clock_vehicle(self) -> int | None:
        if self.clock == "sim":
            return None
        have = [s for s in self.vehicles if self.channels.get(f"/vehicle{s}/local_position_ned")]
        return min(have) if have else None

    def _position_sources(self) -> dict[int, str]:
        """Per vehicle, the first of pose, state, LOCAL_POSITION_NED that has messages."""
        out = {}
        for s in self.vehicles:
            for src, topic in (("pose", f"/vehicle{s}/pose"), ("state", f"/vehicle{s}/state"),
                               ("lpn", f"/vehicle{s}/local_position_ned")):
                if self.channels.get(topic):
                    out[s] = src
                    break
        return out

    def _wanted(self, topic: str) -> bool:
        if self.purpose == "plot":
            return _wanted_json(topic)
        veh = _VEHICLE_RE.match(topic)
        if veh:
            s = int(veh.group(1))
            if _LPN_RE.match(topic) and s == self._clock_vehicle:
                return True
            if self.purpose == "texts":
                return topic == f"/vehicle{s}/statustext"
            src = self.pos_source.get(s)
            return bool((src == "pose" and _POSE_RE.match(topic)) or (src == "state" and _STATE_RE.match(topic))
                        or (src == "lpn" and _LPN_RE.match(topic)))
        if self.purpose == "texts":
            ch = self.channel_info.get(topic)
            return topic == "/log" or (ch is not None and ch.schema_name == "swarm.Event")
        return topic in ("/log", "/mission/result") or _is_collision_topic(topic)

    def _take(self, m: LogMessage) -> None:
        t, topic = m.log_time_ns, m.topic
        if self.clock == "sim" and m.publish_time_ns > 0 and m.publish_time_ns != t:
            self._widen_wall(m.publish_time_ns)   # wall time, from every message read (a writer not given one
                                                  # publishes at the log time: no wall time in it)
        if len(m.data) > MAX_JSON_BYTES:
            return
        try:
            d = m.json()
        except (ValueError, RecursionError):
            return
        if not isinstance(d, dict):
            return
        try:
            self._take_json(t, topic, d)
        except (AttributeError, TypeError, ValueError, OverflowError):   # a record of the wrong shape
            return

    def _widen_wall(self, wall: int) -> None:
        if self.wall_range:
            self.wall_range = [min(self.wall_range[0], wall), max(self.wall_range[1], wall)]
        else:
            self.wall_range = [wall, wall]

    def _take_json(self, t: int, topic: str, d: dict[str, Any]) -> None:
        wall = d.get("wall_time_ns")
        if isinstance(wall, int) and not isinstance(wall, bool):
            self._widen_wall(wall)
            if self.clock == "sim" and (not self.wall_clock or t >= self.wall_clock[-1][0] + CLOCK_STEP_NS):
                self.wall_clock.append((t, wall))
        veh = _VEHICLE_RE.match(topic)
        sysid = int(veh.group(1)) if veh else None
        if _LPN_RE.match(topic):
            if sysid == self._clock_vehicle and isinstance(d.get("time_boot_ms"), (int, float)):
                clock = self.sim_clock[sysid]
                if not clock or t >= clock[-1][0] + CLOCK_STEP_NS:
                    clock.append((t, float(d["time_boot_ms"]) / 1e3))
                else:
                    self._clock_last = (t, float(d["time_boot_ms"]) / 1e3)
            if self.purpose == "texts":
                return
        if self.purpose == "texts":
            if topic == "/log" and d.get("name") in {f"vehicle{s}" for s in self._stx}:
                return    # the same STATUSTEXT as on /vehicleN/statustext
            self.texts.append((t, topic, d))
            return
        pos: tuple[float, float, float] | None = None
        if _POSE_RE.match(topic):
            pos = _xyz(d.get("pose", {}).get("position"))
            if self.purpose == "plot":
                assert sysid is not None        # (the topic is /vehicleN/...)
                self.pos["pose"][sysid].add(t, pos)
        elif _STATE_RE.match(topic):
            pos = _xyz(d.get("pos"))
            if self.purpose == "plot":
                assert sysid is not None
                self.pos["state"][sysid].add(t, pos)
                self.vel["state"][sysid].add(t, _xyz(d.get("vel")))
        elif _LPN_RE.match(topic):
            pos = _ned_to_enu(d.get("x"), d.get("y"), d.get("z"))
            if self.purpose == "plot":
                assert sysid is not None
                self.pos["lpn"][sysid].add(t, pos)
                self.vel["lpn"][sysid].add(t, _ned_to_enu(d.get("vx"), d.get("vy"), d.get("vz")))
        elif _SPT_OUT_RE.match(topic):
            assert sysid is not None
            self.setpoints["out"][sysid].add(t, _ned_to_enu(d.get("vx"), d.get("vy"), d.get("vz")))
        elif topic == "/planner/setpoint":
            if d.get("sysid") is not None:
                sp = _xyz({"x": d.get("vx"), "y": d.get("vy"), "z": d.get("vz")})
                self.setpoints["planner"][int(d["sysid"])].add(t, sp)
        elif topic == "/mission/result":
            self.mission_result = d
        elif topic == "/scene":
            self.scene = d
        elif topic == "/log":
            if str(d.get("name", "")).lower() == "collision":
                self.collision_logs += 1
        elif _is_collision_topic(topic):
            self.collision_events += 1
        if self.separation is not None and sysid is not None and pos is not None:
            src = self.pos_source.get(sysid)
            if (src == "pose" and _POSE_RE.match(topic)) or (src == "state" and _STATE_RE.match(topic)) \
                    or (src == "lpn" and _LPN_RE.match(topic)):
                self.separation.add(sysid, t, pos)

    def _clock_pairs(self) -> list[tuple[int, float]]:
        if self._clock_vehicle is None:
            return []
        clock = sorted(self.sim_clock.get(self._clock_vehicle, []))
        last = self._clock_last
        if last is not None and (not clock or last[0] > clock[-1][0]):
            clock.append(last)
        return clock

    def time_axis(self) -> tuple[Callable[[Any], np.ndarray], str]:
        """Log time (ns) -> seconds since the log start, for plots and every ``t=`` shown: sim time when the
        log has it (log times on the sim clock, or the vehicles' time_boot_ms in a wall-clock log), so
        `--speedup` flights show their true rates; else wall-clock seconds."""
        t0 = self.start_ns or 0

        def since_start_s(t: Any) -> np.ndarray:   # int64 first: epoch ns do not fit a float's mantissa
            return (np.asarray(t, dtype=np.int64) - t0).astype(float) / 1e9

        if self.clock == "sim":
            return since_start_s, "sim time [s]"
        clock = self._clock_pairs()
        if len(clock) >= 2:   # one vehicle's clock: separate autopilots need not share one
            log_s, sim_s = since_start_s([c[0] for c in clock]), np.array([c[1] for c in clock])
            rate = (sim_s[-1] - sim_s[0]) / max(log_s[-1] - log_s[0], 1e-9)   # sim s per log s, for the ends

            def to_sim(t: Any) -> np.ndarray:
                x = since_start_s(t)
                inside = np.interp(x, log_s, sim_s)
                return np.where(x < log_s[0], sim_s[0] + (x - log_s[0]) * rate,
                                np.where(x > log_s[-1], sim_s[-1] + (x - log_s[-1]) * rate, inside))

            sim0 = float(to_sim(t0))
            return (lambda t: to_sim(t) - sim0), "sim time [s]"
        return since_start_s, "log time [s]"

    def wall_ns(self, t: int, record: dict[str, Any] | None = None) -> int | None:
        """Wall-clock ns of a message at log time ``t``: the log time itself in a wall-clock log, else the
        record's own ``wall_time_ns``, else interpolated from the records that carry one."""
        if self.clock != "sim":
            return t
        if record is not None and isinstance(record.get("wall_time_ns"), int):
            return int(record["wall_time_ns"])
        return _interp_wall(self.wall_clock, t)

    def positions(self, sysid: int) -> tuple[str, np.ndarray, np.ndarray] | None:
        """Best position source for a vehicle: pose channel, else state, else LOCAL_POSITION_NED."""
        for src in ("pose", "state", "lpn"):
            s = self.pos[src].get(sysid)
            if s is not None and len(s):
                return (src, *s.arrays())
        return None

    def velocities(self, sysid: int) -> tuple[str, np.ndarray, np.ndarray] | None:
        for src in ("state", "lpn"):
            s = self.vel[src].get(sysid)
            if s is not None and len(s) and np.isfinite(s.arrays()[1]).any():
                return (src, *s.arrays())
        p = self.positions(sysid)
        if p is None or len(p[1]) < 2:
            return None
        t, xyz = p[1], p[2]
        dt = np.diff(t) / 1e9
        ok = dt > 0
        v = np.diff(xyz, axis=0)[ok] / dt[ok, None]
        return ("d(pos)/dt", t[1:][ok], v)

    def setpoint(self, sysid: int) -> tuple[str, np.ndarray, np.ndarray] | None:
        for src in ("planner", "out"):
            s = self.setpoints[src].get(sysid)
            if s is not None and len(s):
                return (src, *s.arrays())
        return None


def _interp_wall(pairs: list[tuple[int, int]], t: int) -> int | None:
    """Wall ns at log time ``t`` from (log time, wall ns) pairs; the ends extend at one wall s per log s."""
    if not pairs:
        return None
    i = bisect.bisect_right(pairs, (t, math.inf)) - 1
    if i < 0:
        return pairs[0][1] + (t - pairs[0][0])
    if i >= len(pairs) - 1:
        return pairs[-1][1] + (t - pairs[-1][0])
    (a, wa), (b, wb) = pairs[i], pairs[i + 1]
    return wa + (wb - wa) * (t - a) // max(b - a, 1)


def info(path: str | Path) -> dict[str, Any]:
    """Summary of a flight log; raises LogError for a missing file, a non-MCAP, or no vehicles. Reads the
    statistics and indexes, and decodes only each vehicle's positions, one vehicle's sim clock, /log, the
    collision events and /mission/result."""
    data = _LogData(path, "info")
    if not data.vehicles:
        raise LogError(path, "no vehicles in log (no /vehicleN/... channels)")
    to_s, t_label = data.time_axis()
    span = (data.end_ns - data.start_ns) / 1e9 if data.start_ns is not None and data.end_ns is not None else 0.0
    if data.clock == "sim":
        sim_duration: float | None = span
        duration = (data.wall_range[1] - data.wall_range[0]) / 1e9 if data.wall_range else None
    else:
        duration = span
        sim_duration = float(to_s(data.end_ns)) if t_label.startswith("sim") and data.end_ns is not None else None
    sources = {data.pos_source[s] for s in data.vehicles if s in data.pos_source}
    n_events, n_logs = data.collision_events, data.collision_logs
    return {
        "path": str(data.log.path),
        "truncated": data.log.truncated,
        "metadata": data.log.metadata.get("swarm", {}),
        "clock": data.clock,                 # what log times count: "sim" or "wall" (older logs)
        "time_axis": "sim" if t_label.startswith("sim") else "log",   # the clock of every *_time_s below
        "vehicles": sorted(data.vehicles),
        "start_ns": data.start_ns,
        "end_ns": data.end_ns,
        "duration_s": duration,              # wall seconds (None: a sim-clock log whose records carry no wall time)
        "sim_duration_s": sim_duration,      # None without a sim clock (no LOCAL_POSITION_NED in a wall-clock log)
        "message_count": sum(data.channels.values()),
        "channels": dict(sorted(data.channels.items())),
        "schemas": dict(sorted(data.schemas.items())),
        "mavlink_types": dict(sorted(data.mavlink_types.items())),
        "separation": data.separation.result(to_s, sources, "sim" if t_label.startswith("sim") else "log")
        if data.separation is not None else None,
        # collision events are authoritative; /log "collision" entries count only without them
        "collisions": n_events if n_events else n_logs,
        "collision_events": n_events,
        "collision_logs": n_logs,
        "mission_result": data.mission_result,
    }


def format_info(summary: dict[str, Any]) -> str:
    """Printable text for an :func:`info` dict."""
    note = "  (TRUNCATED: run recover)" if summary["truncated"] else ""
    lines = [f"flight log  {summary['path']}{note}"]
    for k, v in summary["metadata"].items():
        if k != "clock":
            lines.append(f"  {k}: {v if str(v).strip() else '(none)'}")
    lines.append(f"vehicles    {', '.join(str(v) for v in summary['vehicles'])}")
    sim, wall = summary.get("sim_duration_s"), summary.get("duration_s")
    n = summary["message_count"]
    if summary.get("clock") == "sim":
        wall_text = f" ({wall:.2f} s wall)" if wall is not None else ""
        lines.append(f"duration    {sim:.2f} s sim{wall_text}, {n} messages")
    else:
        sim_text = f" ({sim:.2f} s sim)" if sim is not None else ""
        lines.append(f"duration    {wall:.2f} s wall{sim_text}, {n} messages")
    clock = "sim" if summary.get("time_axis", "sim" if sim is not None else "log") == "sim" else "wall"
    stamps = "sim-time" if summary.get("clock") == "sim" else "wall-clock"
    lines.append(f"times       t= is {clock} seconds since the log start, as on the plot's axis "
                 f"(messages carry {stamps} stamps)")
    sep = summary["separation"]
    if sep:
        lines.append(
            f"separation  min 3-D {sep['min_3d_m']:.2f} m (vehicles {sep['min_3d_pair']}, "
            f"t={sep['min_3d_time_s']:.1f} s {clock}), min horizontal {sep['min_horizontal_m']:.2f} m "
            f"(vehicles {sep['min_horizontal_pair']}, t={sep['min_horizontal_time_s']:.1f} s {clock}) "
            f"[{sep['source']}]"
        )
    else:
        lines.append("separation  n/a (fewer than two vehicles with positions)")
    lines.append(f"collisions  {summary['collisions']}")
    result = summary["mission_result"]
    lines.append(f"mission     {result if result is not None else 'n/a'}")
    lines.append("channels")
    width = max((len(t) for t in summary["channels"]), default=0)
    lines += [f"  {t:<{width}}  {n}" for t, n in summary["channels"].items()]
    if summary["mavlink_types"]:
        lines.append("mavlink frames")
        lines += [f"  {t:<{width}}  {n}" for t, n in summary["mavlink_types"].items()]
    return "\n".join(lines)


_SEVERITY = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")


def texts(path: str | Path) -> list[dict[str, Any]]:
    """Every STATUSTEXT and /log line, and every event (the ``swarm.Event`` topics: /planner/*, /mission/*,
    /link/*, /sim/collision, ...), in log-time order: ``sim_s`` (sim seconds since the log start, None without
    a sim clock), ``wall_ns`` (Unix ns), ``topic``, ``kind`` ("text" or "event"), ``source``, ``level``,
    ``text``. A vehicle's STATUSTEXT is taken from /vehicleN/statustext when the log has it, else from /log."""
    data = _LogData(path, "texts")
    to_s, t_label = data.time_axis()
    sim_ok = t_label.startswith("sim")
    out = []
    for t, topic, d in data.texts:
        if topic == "/log":
            lvl = d.get("level")
            level = S.LOG_LEVELS[lvl] if isinstance(lvl, int) and 0 <= lvl < len(S.LOG_LEVELS) else str(lvl)
            kind, source, text = "text", str(d.get("name", "")), str(d.get("message", ""))
        elif topic.endswith("/statustext"):
            sev = d.get("severity")
            level = _SEVERITY[sev] if isinstance(sev, int) and 0 <= sev < len(_SEVERITY) else str(sev)
            kind, source, text = "text", topic.split("/")[1], str(d.get("text", ""))
        else:
            payload = {k: v for k, v in d.items() if k != "wall_time_ns"}
            kind, source, level, text = "event", topic, "", json.dumps(payload, separators=(",", ":"))
        out.append({"sim_s": float(to_s(np.array([t]))[0]) if sim_ok else None, "wall_ns": data.wall_ns(t, d),
                    "log_time_ns": t, "topic": topic, "kind": kind, "source": source, "level": level,
                    "text": text})
    return _merge_event_lines(out)


def _merge_event_lines(entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The ground station writes an event with a level twice: on its topic and as a /log line
    ``"topic: payload"`` at the same time. Keep the event, with the line's level."""
    events = {(e["log_time_ns"], e["topic"].lstrip("/")): e for e in entries if e["kind"] == "event"}
    out = []
    for e in entries:
        if e["kind"] == "text" and e["topic"] == "/log" and e["source"] == "ground_station":
            ev = events.get((e["log_time_ns"], e["text"].split(": ", 1)[0]))
            if ev is not None:
                ev["level"] = e["level"]
                continue
        out.append(e)
    return out


def format_texts(entries: list[dict[str, Any]]) -> str:
    """One line per entry: sim seconds, wall-clock time (local), source, level, text."""
    if not entries:
        return "no STATUSTEXTs, log lines or events in this log"
    walls = [e["wall_ns"] for e in entries if e["wall_ns"] is not None]
    day = time.strftime("%Y-%m-%d", time.localtime(walls[0] / 1e9)) if walls else "?"
    lines = [f"{'sim s':>9}  {'wall ' + day:<12}  source / level / text (sim s: since the log start)"]
    width = max(len(e["source"]) for e in entries)
    for e in entries:
        sim = f"{e['sim_s']:9.3f}" if e["sim_s"] is not None else f"{'-':>9}"
        if e["wall_ns"] is not None:
            w = e["wall_ns"]
            wall = time.strftime("%H:%M:%S", time.localtime(w // 10**9)) + f".{(w // 10**6) % 1000:03d}"
        else:
            wall = "-"
        text = e["text"].replace("\r", "\\r").replace("\n", "\\n")
        level = f"{e['level']:<8} " if e["kind"] == "text" or e["level"] else ""
        lines.append(f"{sim}  {wall:<12}  {e['source']:<{width}}  {level}{text}")
    return "\n".join(lines)


def export_tlog(mcap_path: str | Path, tlog_path: str | Path) -> int:
    """Write every raw ``/vehicle*/mavlink/*`` frame in log-time order as a tlog
    (``[uint64 big-endian µs since epoch][frame]`` repeated), streaming. Returns the frame count. In a
    sim-clock log, a frame's wall time comes from the records around it that carry ``wall_time_ns``."""
    log = FlightLog(mcap_path)
    wall: Callable[[int], int] = lambda t: t   # noqa: E731
    if log.clock == "sim":
        pairs: list[tuple[int, int]] = []
        first = min((int(v.group(1)) for t in log.stats().topics if (v := _VEHICLE_RE.match(t))), default=None)
        clock_topics = {f"/vehicle{first}/pose", f"/vehicle{first}/state", "/log"}
        for m in log.messages(clock_topics):
            try:
                w = json.loads(m.data).get("wall_time_ns") if len(m.data) <= MAX_JSON_BYTES else None
            except (ValueError, RecursionError, AttributeError):
                continue
            if isinstance(w, int) and (not pairs or m.log_time_ns >= pairs[-1][0] + CLOCK_STEP_NS):
                pairs.append((m.log_time_ns, w))

        def wall(t: int) -> int:
            if t >= EPOCH_NS_MIN or not pairs:   # already a wall-clock stamp (or nothing to map it with)
                return t
            return _interp_wall(pairs, t) or t

    out = Path(tlog_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    count = 0
    try:
        with open(out, "wb") as f:
            for m in log.messages(lambda t: bool(_RAW_RE.match(t))):
                f.write(struct.pack(">Q", max(wall(m.log_time_ns), 0) // 1000))
                f.write(m.data)
                count += 1
    except BaseException:
        out.unlink(missing_ok=True)
        raise
    if count == 0:
        out.unlink()
        raise LogError(mcap_path, "no vehicles in log (no raw /vehicleN/mavlink/* frames to export)")
    return count


def _draw_scene_xy(ax: Any, scene: Any) -> None:
    from matplotlib.patches import Circle, Rectangle

    for e in (scene or {}).get("entities", []):
        goal = str(e.get("id", "")).startswith("goal_")
        if str(e.get("id", "")).startswith("vehicle_"):
            continue
        for c in e.get("cubes", []):
            p, s, rgba = c["pose"]["position"], c["size"], c["color"]
            ax.add_patch(Rectangle((p["x"] - s["x"] / 2, p["y"] - s["y"] / 2), s["x"], s["y"],
                                   color=(rgba["r"], rgba["g"], rgba["b"]), alpha=0.6))
        for c in e.get("cylinders", []) + e.get("spheres", []):
            p, s, rgba = c["pose"]["position"], c["size"], c["color"]
            ax.add_patch(Circle((p["x"], p["y"]), s["x"] / 2, color=(rgba["r"], rgba["g"], rgba["b"]),
                                alpha=0.35 if goal else 0.6))


def plot(mcap_path: str | Path, png_path: str | Path, max_vehicle_panels: int = 12) -> Path:
    """PNG with top-down and 3-D trajectories, altitude vs time, and per-vehicle velocity vs
    setpoint (ENU). Uses the Agg canvas directly, so no pyplot state or display is touched."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.gridspec import GridSpec

    data = _LogData(mcap_path)
    vehicles = sorted(data.vehicles)
    if not vehicles:
        raise LogError(mcap_path, "no vehicles in log (no /vehicleN/... channels)")
    to_s, t_label = data.time_axis()
    panels = vehicles[:max_vehicle_panels]
    rows = 1 + math.ceil(len(panels) / 3)
    fig = Figure(figsize=(16, 4.8 * rows))
    FigureCanvasAgg(fig)
    gs = GridSpec(rows, 3, figure=fig)
    ax_xy = fig.add_subplot(gs[0, 0])
    ax_3d = fig.add_subplot(gs[0, 1], projection="3d")
    ax_alt = fig.add_subplot(gs[0, 2])
    _draw_scene_xy(ax_xy, data.scene)
    for s in vehicles:
        p = data.positions(s)
        if p is None:
            continue
        t, xyz = to_s(p[1]), p[2]
        (line,) = ax_xy.plot(xyz[:, 0], xyz[:, 1], label=f"vehicle{s}")
        ax_xy.plot(xyz[:1, 0], xyz[:1, 1], "o", color=line.get_color())
        ax_xy.plot(xyz[-1:, 0], xyz[-1:, 1], "x", color=line.get_color())
        ax_3d.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], color=line.get_color())
        ax_alt.plot(t, xyz[:, 2], color=line.get_color(), label=f"vehicle{s}")
    ax_xy.set(title="top-down trajectories (ENU)", xlabel="x east [m]", ylabel="y north [m]")
    ax_xy.set_aspect("equal", adjustable="datalim")
    if len(vehicles) <= LEGEND_MAX_VEHICLES:         # (a legend of 64 names runs over the panels below it)
        ax_xy.legend(fontsize=8)
    else:
        ax_xy.text(0.01, 0.99, f"{len(vehicles)} vehicles: o start, x end", transform=ax_xy.transAxes,
                   va="top", fontsize=8)
    ax_3d.set(title="3-D trajectories", xlabel="x [m]", ylabel="y [m]", zlabel="z up [m]")
    ax_alt.set(title="altitude", xlabel=t_label, ylabel="z up [m]")
    for i, s in enumerate(panels):
        ax = fig.add_subplot(gs[1 + i // 3, i % 3])
        vel, sp = data.velocities(s), data.setpoint(s)
        for k, (axis, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"), strict=True)):
            if vel is not None:
                ax.plot(to_s(vel[1]), vel[2][:, k], color=color, label=f"v{axis}")
            if sp is not None:
                ax.step(to_s(sp[1]), sp[2][:, k], "--", where="post", color=color, label=f"v{axis} sp")
        src = f"{vel[0] if vel else '-'} / {sp[0] if sp else '-'}"
        ax.set(title=f"vehicle{s}: velocity vs setpoint (ENU) [{src}]", xlabel=t_label, ylabel="m/s")
        if vel is not None or sp is not None:
            ax.legend(fontsize=7, ncol=2)
        else:
            ax.text(0.5, 0.5, "no velocity or setpoint data", ha="center", transform=ax.transAxes)
    if len(vehicles) > len(panels):
        fig.suptitle(f"velocity panels for the first {len(panels)} of {len(vehicles)} vehicles")
        fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.4 / fig.get_figheight()))   # (room for that title)
    else:
        fig.tight_layout()
    out = Path(png_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    return out
