"""Flight-log tools: summary (``info``), tlog export, plots, and ``main(argv)`` for a CLI
(subcommands ``info LOG``, ``recover LOG OUT``, ``tlog LOG OUT``, ``plot LOG OUT``)."""

from __future__ import annotations

import importlib
import itertools
import math
import re
import struct
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .reader import FlightLog, LogError, LogMessage

_VEHICLE_RE = re.compile(r"^/vehicle(\d+)/")
_RAW_RE = re.compile(r"^/vehicle(\d+)/mavlink/(in|out)$")
_POSE_RE = re.compile(r"^/vehicle(\d+)/pose$")
_STATE_RE = re.compile(r"^/vehicle(\d+)/state$")
_LPN_RE = re.compile(r"^/vehicle(\d+)/local_position_ned$")
_SPT_OUT_RE = re.compile(r"^/vehicle(\d+)/out/set_position_target_local_ned$")
SEPARATION_BIN_S = 0.1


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
    """Time-stamped 3-vectors (ns, ENU)."""

    def __init__(self) -> None:
        self.t: list[int] = []
        self.v: list[tuple[float, float, float]] = []

    def add(self, t: int, v: tuple[float, float, float] | None) -> None:
        if v is not None:
            self.t.append(t)
            self.v.append(v)

    def __len__(self) -> int:
        return len(self.t)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.t, dtype=np.int64), np.asarray(self.v, dtype=float).reshape(-1, 3)


class _LogData:
    """Everything ``info`` and ``plot`` need, gathered in one pass over the log."""

    def __init__(self, path: str | Path):
        self.log = FlightLog(path)
        self.channels: Counter[str] = Counter()
        self.schemas: Counter[str] = Counter()
        self.mavlink_types: Counter[str] = Counter()
        self.vehicles: set[int] = set()
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.pos: dict[str, dict[int, _Series]] = {k: defaultdict(_Series) for k in ("pose", "state", "lpn")}
        self.vel: dict[str, dict[int, _Series]] = {k: defaultdict(_Series) for k in ("state", "lpn")}
        self.setpoints: dict[str, dict[int, _Series]] = {k: defaultdict(_Series) for k in ("planner", "out")}
        self.collision_events: list[dict[str, Any]] = []
        self.collision_logs: list[dict[str, Any]] = []
        self.mission_result: Any = None
        self.scene: Any = None
        self._names: dict[str, dict[int, str]] = {}
        # per vehicle: (log time ns, its sim time s) from LOCAL_POSITION_NED time_boot_ms
        self.sim_clock: defaultdict[int | None, list[tuple[int, float]]] = defaultdict(list)
        for m in self.log.messages():
            self._take(m)

    def _msg_name(self, dialect: str, msgid: int) -> str:
        names = self._names.get(dialect)
        if names is None:
            try:
                mod = importlib.import_module(f"pymavlink.dialects.v20.{dialect}")
                names = {i: c.msgname for i, c in mod.mavlink_map.items()}
            except ImportError:
                names = {}
            self._names[dialect] = names
        return names.get(msgid, f"MSGID_{msgid}")

    def _take(self, m: LogMessage) -> None:
        t, topic = m.log_time_ns, m.topic
        self.channels[topic] += 1
        self.schemas[m.schema_name or "(none)"] += 1
        self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
        self.end_ns = t if self.end_ns is None else max(self.end_ns, t)
        veh = _VEHICLE_RE.match(topic)
        if veh:
            self.vehicles.add(int(veh.group(1)))
        if _RAW_RE.match(topic):
            msgid = _raw_msgid(m.data)
            if msgid is not None:
                dialect = m.channel_metadata.get("dialect", "ardupilotmega")
                self.mavlink_types[self._msg_name(dialect, msgid)] += 1
            return
        if not _wanted_json(topic):
            return
        try:
            d = m.json()
        except ValueError:
            return
        if not isinstance(d, dict):
            return
        sysid = int(veh.group(1)) if veh else None
        if _POSE_RE.match(topic):
            self.pos["pose"][sysid].add(t, _xyz(d.get("pose", {}).get("position")))
        elif _STATE_RE.match(topic):
            self.pos["state"][sysid].add(t, _xyz(d.get("pos")))
            self.vel["state"][sysid].add(t, _xyz(d.get("vel")))
        elif _LPN_RE.match(topic):
            if isinstance(d.get("time_boot_ms"), (int, float)):
                self.sim_clock[sysid].append((t, float(d["time_boot_ms"]) / 1e3))
            self.pos["lpn"][sysid].add(t, _ned_to_enu(d.get("x"), d.get("y"), d.get("z")))
            self.vel["lpn"][sysid].add(t, _ned_to_enu(d.get("vx"), d.get("vy"), d.get("vz")))
        elif _SPT_OUT_RE.match(topic):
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
                self.collision_logs.append({"t_ns": t, "message": d.get("message", "")})
        elif _is_collision_topic(topic):
            self.collision_events.append({"t_ns": t, "topic": topic, "payload": d})

    def time_axis(self) -> tuple[Callable[[np.ndarray], np.ndarray], str]:
        """Log time (ns) -> seconds for plots: sim time (from the vehicles' time_boot_ms) when the log has it,
        so `--speedup` flights plot at their true rates; else wall-clock seconds since the log start."""
        t0 = self.start_ns or 0

        def since_start_s(t: Any) -> np.ndarray:   # int64 first: epoch ns do not fit a float's mantissa
            return (np.asarray(t, dtype=np.int64) - t0).astype(float) / 1e9

        clock = self.sim_clock[min(self.sim_clock, key=lambda k: -1 if k is None else k)] if self.sim_clock else []
        if len(clock) >= 2:   # one vehicle's clock: separate autopilots need not share one
            clock.sort()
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


def _min_separation(data: _LogData) -> dict[str, Any] | None:
    """Minimum pairwise 3-D and horizontal separation, positions binned to 0.1 s (last sample)."""
    tracks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    sources = set()
    for s in sorted(data.vehicles):
        p = data.positions(s)
        if p is not None:
            sources.add(p[0])
            ok = np.isfinite(p[2]).all(axis=1)
            if ok.any():
                tracks[s] = (p[1][ok], p[2][ok])
    if len(tracks) < 2 or data.start_ns is None:
        return None
    bin_ns = int(SEPARATION_BIN_S * 1e9)
    binned = {}
    for s, (t, xyz) in tracks.items():
        b = (t - data.start_ns) // bin_ns
        uniq, first_rev = np.unique(b[::-1], return_index=True)
        binned[s] = (uniq, xyz[len(b) - 1 - first_rev])
    best: dict[str, Any] = {"3d": (math.inf, None, None), "horizontal": (math.inf, None, None)}
    for a, b in itertools.combinations(sorted(binned), 2):
        common, ia, ib = np.intersect1d(binned[a][0], binned[b][0], return_indices=True)
        if not len(common):
            continue
        diff = binned[a][1][ia] - binned[b][1][ib]
        dists = {"3d": np.linalg.norm(diff, axis=1), "horizontal": np.linalg.norm(diff[:, :2], axis=1)}
        for key, d in dists.items():
            k = int(np.argmin(d))
            if d[k] < best[key][0]:
                best[key] = (float(d[k]), [a, b], float(common[k] * SEPARATION_BIN_S))
    if best["3d"][1] is None:
        return None
    out: dict[str, Any] = {"source": "/".join(sorted(sources)), "bin_s": SEPARATION_BIN_S}
    for key in ("3d", "horizontal"):
        out[f"min_{key}_m"], out[f"min_{key}_pair"], out[f"min_{key}_time_s"] = best[key]
    return out


def info(path: str | Path) -> dict[str, Any]:
    """Summary of a flight log; raises LogError for a missing file, a non-MCAP, or no vehicles."""
    data = _LogData(path)
    if not data.vehicles:
        raise LogError(path, "no vehicles in log (no /vehicleN/... channels)")
    duration = (data.end_ns - data.start_ns) / 1e9 if data.start_ns is not None else 0.0
    n_events, n_logs = len(data.collision_events), len(data.collision_logs)
    to_s, t_label = data.time_axis()
    sim_duration = float(to_s(data.end_ns)) if t_label.startswith("sim") and data.end_ns is not None else None
    return {
        "path": str(data.log.path),
        "truncated": data.log.truncated,
        "metadata": data.log.metadata.get("swarm", {}),
        "vehicles": sorted(data.vehicles),
        "start_ns": data.start_ns,
        "end_ns": data.end_ns,
        "duration_s": duration,
        "sim_duration_s": sim_duration,     # None without a LOCAL_POSITION_NED stream
        "message_count": sum(data.channels.values()),
        "channels": dict(sorted(data.channels.items())),
        "schemas": dict(sorted(data.schemas.items())),
        "mavlink_types": dict(sorted(data.mavlink_types.items())),
        "separation": _min_separation(data),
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
        lines.append(f"  {k}: {v}")
    lines.append(f"vehicles    {', '.join(str(v) for v in summary['vehicles'])}")
    sim = summary.get("sim_duration_s")
    sim_text = f" ({sim:.2f} s sim)" if sim is not None else ""
    lines.append(f"duration    {summary['duration_s']:.2f} s wall{sim_text}, {summary['message_count']} messages")
    sep = summary["separation"]
    if sep:
        lines.append(
            f"separation  min 3-D {sep['min_3d_m']:.2f} m (vehicles {sep['min_3d_pair']}, "
            f"t={sep['min_3d_time_s']:.1f} s), min horizontal {sep['min_horizontal_m']:.2f} m "
            f"(vehicles {sep['min_horizontal_pair']}, t={sep['min_horizontal_time_s']:.1f} s) "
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


def export_tlog(mcap_path: str | Path, tlog_path: str | Path) -> int:
    """Write every raw ``/vehicle*/mavlink/*`` frame in log-time order as a tlog
    (``[uint64 big-endian µs since epoch][frame]`` repeated). Returns the frame count."""
    log = FlightLog(mcap_path)
    out = Path(tlog_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    count = 0
    with open(out, "wb") as f:
        for m in log.messages(lambda t: bool(_RAW_RE.match(t))):
            f.write(struct.pack(">Q", m.log_time_ns // 1000))
            f.write(m.data)
            count += 1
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
    ax_xy.legend(fontsize=8)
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
    fig.tight_layout()
    out = Path(png_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    return out
