"""Soak benchmark (issue 13 item 10): does `swarm sim` stay up and flat in memory for half an hour of hostile use?

    PYTHONPATH=. .venv/bin/python bench/soak.py [--duration-s 1800] [--vehicles 16] [--loss 0.05] [--seed 0]

Runs, all on loopback, every socket bound before it is used:
- `swarm sim --vehicles N --speedup 1 --udp-base 0 --tcp-base 0 --control` (a subprocess, as a user starts it;
  SIM_BATT_DRAIN 0, since half an hour of missions would empty the batteries), alone for --quiet-s first: the
  deadline-miss baseline of the same run;
- a ground station (its own process) flying a scripted mission (bench/soak_peers.py: set_param, GUIDED, arm, takeoff,
  two formations, a velocity leg, a hold, an uploaded AUTO mission on one vehicle, land) with vehicles 1..N-1,
  one mission after another for the whole run, each with its own GroundStation and MCAP log, as `swarm fly`;
- a lossy UDP relay between that ground station and every vehicle it flies, dropping --loss of the datagrams in
  each direction (seeded);
- a fuzzing peer: malformed, truncated, random and oversized datagrams at every vehicle, valid-but-hostile
  frames with random values (arming, takeoffs, parameters, missions, signing set-up, NaN setpoints) at vehicle
  N, which no ground station flies; over UDP from a new source port every 5 s and over TCP (a standing
  connection to vehicle N and to a flown vehicle, and short-lived connections closed by FIN or RST).
It samples VmRSS (and threads, descriptors) of every process from /proc every --sample-s seconds and the sim's
clock over its control socket, and watches for a sim that exits or stops ticking and a ground station that
exits or stays on one mission step longer than twice its timeout (plus a minute).

Goals: sim RSS growth <= 5 % (median of the first minute after warm-up to the median of the last minute), no
crash or hang of the sim or the ground station, every mission ends in success or a clean, logged failure, no
traceback in any log. Reported too: deadline misses, the drop counters the sim logs (SYS_STATUS.errors_comm),
missions completed and failed, the ground station's RSS. Exits 1 if a goal is missed.
docs/benchmarks.md ("Soak") records a run.
"""

from __future__ import annotations

import argparse
import ast
import collections
import json
import multiprocessing as mp
import os
import platform
import queue
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "bench"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from soak_peers import fuzz_main, gcs_main, proxy_main, write_mission  # noqa: E402

from ground_station.mission_file import load_mission_file  # noqa: E402
from swarm_cli.processes import OutputWatcher, StartError, stop_process  # noqa: E402

GOAL_RSS_GROWTH_PCT = 5.0
MIN_SUCCESS_SHARE = 0.5     # fewer successful missions than this means the soak flew nothing worth measuring
READY_PREFIX = "swarm sim: ready "
DROPS_RE = re.compile(r"vehicle (\d+): dropped packets so far: (\{.*\})")
STOPPED_RE = re.compile(r"swarm sim: stopped after ([\d.]+) sim s in ([\d.]+) wall s \(([\d.]+)x\), "
                        r"deadline misses (\d+)/(\d+)")
SIM_SETTLE_S = 5.0          # seconds after the sim is ready before its quiet baseline is measured
SIM_STALL_S = 30.0          # the sim's clock standing still this long (wall) is a hang
STEP_SLACK_S = 60.0         # a mission step taking 2 x its timeout + this (wall) is a hang


# ---- the sim process and what it prints -----------------------------------------------------------------
class SimOutput:
    """Parses the sim's output, line by line as swarm_cli.processes.OutputWatcher reads it: the ready line, the
    drop counters it logs per vehicle, tracebacks, the last line."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.report: dict | None = None
        self.drops: dict[int, dict[str, int]] = {}
        self.tracebacks: list[list[str]] = []
        self.errors: list[str] = []
        self.stopped: dict | None = None
        self.tail: collections.deque[str] = collections.deque(maxlen=200)
        self.lines = 0
        self._in_traceback: list[str] | None = None

    def start(self) -> None:
        """Read the sim's output in the background; `wait_ready()` then waits for its ready line."""
        self.watcher = OutputWatcher(self.proc, keep=200, on_line=self.feed)

    def wait_ready(self) -> None:
        """No wall deadline: only a sim that exits or prints nothing for a long time fails (RuntimeError)."""
        try:
            self.watcher.wait_ready(progress=print)
        except StartError as exc:
            raise RuntimeError(f"swarm sim did not start: {exc}") from None

    def join(self, timeout: float | None = None) -> None:
        self.watcher.join(timeout)

    def feed(self, line: str) -> None:
        """One line of the sim's output (called in the reading thread)."""
        self.lines += 1
        self.tail.append(line)
        if self._in_traceback is not None:
            self._in_traceback.append(line)
            if not line.startswith((" ", "Traceback")) or len(self._in_traceback) > 60:
                self._in_traceback = None
        if line.startswith(READY_PREFIX) and self.report is None:
            self.report = json.loads(line[len(READY_PREFIX):])
        elif (m := DROPS_RE.search(line)) is not None:
            self.drops[int(m.group(1))] = ast.literal_eval(m.group(2))
        elif line.startswith("Traceback"):
            self._in_traceback = [line]
            if len(self.tracebacks) < 20:
                self.tracebacks.append(self._in_traceback)
        elif (m := STOPPED_RE.search(line)) is not None:
            sim_s, wall_s, speed, misses, ticks = m.groups()
            self.stopped = {"sim_s": float(sim_s), "wall_s": float(wall_s), "speedup": float(speed),
                            "misses": int(misses), "ticks": int(ticks)}
        elif "ERROR" in line or "error:" in line:
            if len(self.errors) < 50:
                self.errors.append(line)


class Control:
    """The sim's control socket: {"cmd": "status"} -> sim_time_s, ticks."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
        self.buf = b""

    def ask(self, cmd: str) -> dict | None:
        try:
            self.sock.sendall(json.dumps({"cmd": cmd}).encode() + b"\n")
            while b"\n" not in self.buf:
                data = self.sock.recv(4096)
                if not data:
                    return None
                self.buf += data
        except OSError:
            return None
        line, _, self.buf = self.buf.partition(b"\n")
        return json.loads(line)

    def close(self) -> None:
        self.sock.close()


CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def proc_status(pid: int) -> dict[str, float] | None:
    """VmRSS (kB), threads, open descriptors and CPU seconds (user + system) of `pid`, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
        fds = len(os.listdir(f"/proc/{pid}/fd"))
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    out: dict[str, float] = {"fds": fds, "cpu_s": (int(stat[11]) + int(stat[12])) / CLOCK_TICKS}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key == "VmRSS":
            out["rss_kb"] = int(value.split()[0])
        elif key == "Threads":
            out["threads"] = int(value)
    return out if "rss_kb" in out else None


# ---- bookkeeping ---------------------------------------------------------------------------------------
@dataclass
class Series:
    """Samples of one process: (seconds since the start, rss_kb, threads, fds, cpu_s)."""
    samples: list[tuple[float, int, int, int, float]] = field(default_factory=list)

    def add(self, t: float, st: dict[str, float] | None) -> None:
        if st is not None:
            self.samples.append((t, int(st["rss_kb"]), int(st.get("threads", 0)), int(st["fds"]), st["cpu_s"]))

    def window(self, t0: float, t1: float, col: int = 1) -> list:
        return [s[col] for s in self.samples if t0 <= s[0] <= t1]

    def growth(self, warmup_s: float, end_s: float, window_s: float) -> dict[str, float]:
        """Median RSS in the first window after warm-up and in the last window before `end_s`, peak and slope."""
        base = self.window(warmup_s, warmup_s + window_s)
        last = self.window(end_s - window_s, end_s)
        after = [s for s in self.samples if warmup_s <= s[0] <= end_s]
        if not base or not last or len(after) < 2:
            return {}
        b, e = statistics.median(base), statistics.median(last)
        ts, rs = [s[0] for s in after], [s[1] for s in after]
        tm, rm = statistics.fmean(ts), statistics.fmean(rs)
        var = sum((t - tm) ** 2 for t in ts)
        slope_kb_s = sum((t - tm) * (r - rm) for t, r in zip(ts, rs, strict=True)) / var if var else 0.0
        cpu_pct = 100 * (after[-1][4] - after[0][4]) / (after[-1][0] - after[0][0])
        return {"base_mb": b / 1024, "end_mb": e / 1024, "peak_mb": max(rs) / 1024, "growth_pct": 100 * (e - b) / b,
                "cpu_pct": cpu_pct,
                "slope_mb_h": slope_kb_s * 3600 / 1024,
                "threads": (min(self.window(warmup_s, end_s, 2)), max(self.window(warmup_s, end_s, 2))),
                "fds": (min(self.window(warmup_s, end_s, 3)), max(self.window(warmup_s, end_s, 3)))}


@dataclass
class Missions:
    ended: list[dict] = field(default_factory=list)
    current: dict | None = None          # {"index", "step", "kind", "since"} of the mission in progress
    exited: bool = False


def machine() -> str:
    try:
        model = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.processor() or platform.machine()
    return f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()} " \
           f"{platform.release()}"


def loadavg() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


# ---- the run -------------------------------------------------------------------------------------------
def soak(args: argparse.Namespace, workdir: Path) -> bool:
    """Run everything, stop everything, print the report; True if every goal was met."""
    ctx = mp.get_context("spawn")
    load_start, t_wall_start = loadavg(), time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    print(f"soak: {args.vehicles} vehicles at 1x for {args.duration_s:g} s, loss {args.loss:.0%} each way, "
          f"seed {args.seed}; work dir {workdir}; load average {load_start}", flush=True)
    warmup_s = min(args.warmup_s, args.duration_s / 3)
    quiet_s = min(args.quiet_s, args.duration_s / 4)
    window_s = min(60.0, args.duration_s / 6)
    sim: subprocess.Popen | None = None
    children: list = []
    control: Control | None = None
    stop_gcs, stop_peers = ctx.Event(), ctx.Event()
    events, relay_ports, proxy_stats, fuzz_stats = ctx.Queue(), ctx.Queue(), ctx.Queue(), ctx.Queue()
    series = {name: Series() for name in ("sim", "gcs", "fuzzer", "relay")}
    missions = Missions()
    problems: list[str] = []             # goals missed, in words
    sim_clock: list[tuple[float, float, int, int]] = []    # (t, sim_time_s, ticks, deadline misses)
    out: SimOutput | None = None
    grace_s = 1200.0                      # every process's own bound beyond the run: a mission to finish, shutdown
    try:
        params = workdir / "soak.parm"
        params.write_text("# half an hour of missions would empty a Crazyflie's battery (low-battery RTL, then\n"
                          "# PreArm refuses): the soak is about the software, so the battery does not drain\n"
                          "SIM_BATT_DRAIN 0\n")
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
        cmd = [sys.executable, "-m", "swarm_cli.main", "sim", "--vehicles", str(args.vehicles), "--speedup", "1",
               "--udp-base", "0", "--tcp-base", "0", "--param-dir", "", "--params", str(params),
               "--seed", str(args.seed), "--control", "--ports-file", str(workdir / "ports.json"),
               "--duration", str(args.duration_s + grace_s)]
        sim = subprocess.Popen(cmd, cwd=workdir, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                               text=True, bufsize=1, start_new_session=True)    # stopped by us, also on Ctrl-C
        out = SimOutput(sim)
        out.start()
        out.wait_ready()
        assert out.report is not None
        vehicles = out.report["vehicles"]
        control = Control(out.report["control"])
        flown = vehicles[:-1]
        # the quiet baseline: the same sim with no peer, after its first seconds (start-up, JIT)
        t0 = time.monotonic() + SIM_SETTLE_S + quiet_s
        while (t := time.monotonic() - t0) < 0:
            st = control.ask("status")
            if t >= -quiet_s and st is not None and st.get("ok"):
                sim_clock.append((t, st["sim_time_s"], st["ticks"], st.get("deadline_misses", 0)))
            if sim.poll() is not None:
                raise RuntimeError("swarm sim exited before the soak began:\n" + "\n".join(out.tail))
            time.sleep(min(args.sample_s, max(0.0, -t)))

        proxy = ctx.Process(target=proxy_main, name="soak-relay", daemon=True,
                            args=([("127.0.0.1", v["udp"]) for v in flown], args.loss, args.seed, relay_ports,
                                  stop_peers, proxy_stats, args.duration_s + grace_s))
        proxy.start()
        children.append(proxy)
        ports = relay_ports.get(timeout=60)
        urls = {v["sysid"]: f"udpout:127.0.0.1:{port}" for v, port in zip(flown, ports, strict=True)}
        mission_path = write_mission(workdir, [v["sysid"] for v in flown])
        step_timeouts = [s.timeout_s for s in load_mission_file(mission_path).steps]
        gcs = ctx.Process(target=gcs_main, name="soak-gcs", daemon=True,
                          args=(str(mission_path), urls, str(workdir), stop_gcs, events,
                                args.duration_s + grace_s))
        gcs.start()
        children.append(gcs)
        fuzzer = ctx.Process(target=fuzz_main, name="soak-fuzzer", daemon=True,
                             args=([(v["sysid"], v["udp"], v["tcp"]) for v in vehicles], args.seed, args.fuzz_hz,
                                   stop_peers, fuzz_stats, args.duration_s + grace_s))
        fuzzer.start()
        children.append(fuzzer)
        pids = {"sim": sim.pid, "gcs": gcs.pid, "fuzzer": fuzzer.pid, "relay": proxy.pid}

        next_sample, next_print = t0, t0 + 60
        finishing_since: float | None = None
        while True:
            now = time.monotonic()
            t = now - t0
            _drain_events(events, missions, now)
            if now >= next_sample:
                next_sample += args.sample_s
                for name, pid in pids.items():
                    series[name].add(t, proc_status(pid))
                st = control.ask("status")
                if st is not None and st.get("ok"):
                    sim_clock.append((t, st["sim_time_s"], st["ticks"], st.get("deadline_misses", 0)))
            if sim.poll() is not None:
                problems.append(f"the sim exited (status {sim.returncode}) at {t:.0f} s")
                break
            if sim_clock and t - _last_tick_change(sim_clock) > SIM_STALL_S:
                problems.append(f"the sim's clock stood still for {SIM_STALL_S:g} s at {t:.0f} s (hang)")
                break
            if not gcs.is_alive() and not missions.exited:
                problems.append(f"the ground station exited (status {gcs.exitcode}) at {t:.0f} s")
                break
            if not (fuzzer.is_alive() and proxy.is_alive()):
                problems.append(f"a peer of the bench died (fuzzer {fuzzer.exitcode}, relay {proxy.exitcode}) at "
                                f"{t:.0f} s: a bench bug, the run says nothing")
                break
            if missions.current is not None:
                cur = missions.current
                limit = 2 * step_timeouts[cur["step"]] + STEP_SLACK_S
                if now - cur["since"] > limit:
                    problems.append(f"mission {cur['index']} stayed on step {cur['step'] + 1} ({cur['kind']}) for "
                                    f"more than {limit:.0f} s (ground station hang)")
                    break
            if finishing_since is None and t >= args.duration_s:
                finishing_since = now
                stop_gcs.set()                     # no new mission; the one in progress finishes
            if missions.exited:
                break
            if now >= next_print:
                next_print += 60
                rss = {k: s.samples[-1][1] / 1024 for k, s in series.items() if s.samples}
                print(f"  {t:6.0f} s: missions {_tally(missions)}, RSS sim {rss.get('sim', 0):.0f} MB, "
                      f"gcs {rss.get('gcs', 0):.0f} MB, sim clock {sim_clock[-1][1] if sim_clock else 0:.0f} s, "
                      f"load {loadavg()}", flush=True)
            time.sleep(0.2)
        t_end = time.monotonic() - t0
        stop_gcs.set()
        stop_peers.set()
        relay_counts = _get(proxy_stats, 15)
        fuzz_counts = _get(fuzz_stats, 15)
        _drain_events(events, missions, time.monotonic())
        sim_status = control.ask("stop")
        control.close()
        control = None
        try:
            sim.wait(60)
        except subprocess.TimeoutExpired:
            problems.append("the sim did not stop within 60 s of the stop command")
        out.join(10)
        load_end = loadavg()
    finally:
        stop_gcs.set()
        stop_peers.set()
        if control is not None:
            control.close()
        for proc in children:
            proc.join(20)
            if proc.is_alive():
                proc.terminate()
                proc.join(5)
        if sim is not None:
            stop_process(sim, grace_s=30)
    assert out is not None
    return report(args, workdir, series, missions, out, sim_clock, relay_counts, fuzz_counts, sim_status, problems,
                  warmup_s, window_s, t_end, load_start, load_end, t_wall_start)


def run(args: argparse.Namespace) -> int:
    """The soak in a work dir of its own, removed afterwards unless --keep or a goal was missed."""
    workdir = Path(tempfile.mkdtemp(prefix="swarm-soak-"))
    ok = False
    try:
        ok = soak(args, workdir)
    finally:
        if ok and not args.keep:
            shutil.rmtree(workdir, ignore_errors=True)
        else:
            print(f"work dir kept: {workdir} (gcs.log, the mission files)")
    return 0 if ok else 1


def _get(q, timeout_s: float) -> dict:
    try:
        return q.get(timeout=timeout_s)
    except queue.Empty:
        return {}


def _drain_events(events, missions: Missions, now: float) -> None:
    while True:
        try:
            ev = events.get_nowait()
        except queue.Empty:
            return
        kind = ev["event"]
        if kind == "start":
            missions.current = {"index": ev["index"], "step": 0, "kind": "start", "since": now}
        elif kind == "step":
            missions.current = {"index": ev["index"], "step": ev["step"], "kind": ev["kind"], "since": now}
        elif kind == "end":
            missions.current = None
            missions.ended.append(ev)
        elif kind == "exit":
            missions.exited = True


def _last_tick_change(clock: list[tuple[float, float, int, int]]) -> float:
    """When (s since the start) the sim's tick count last moved."""
    last_t, last_ticks = clock[-1][0], clock[-1][2]
    for t, _, ticks, _ in reversed(clock):
        if ticks != last_ticks:
            return last_t
        last_t = t
    return clock[0][0]


def _tally(missions: Missions) -> str:
    ok = sum(1 for m in missions.ended if m.get("success"))
    return f"{ok} ok / {len(missions.ended) - ok} failed"


# ---- the report ----------------------------------------------------------------------------------------
def report(args, workdir: Path, series: dict[str, Series], missions: Missions, out: SimOutput,
           sim_clock: list, relay: dict, fuzz: dict, sim_status: dict | None, problems: list[str], warmup_s: float,
           window_s: float, t_end: float, load_start: str, load_end: str, t_wall_start: str) -> bool:
    print()
    print(f"machine: {machine()}")
    print(f"started {t_wall_start}; load average at start {load_start}, at end {load_end}")
    print(f"run: {args.vehicles} vehicles at 1x, {t_end:.0f} s (asked {args.duration_s:g} s, then the mission in "
          f"progress finished), loss {args.loss:.0%} each way, seed {args.seed}, fuzzer {args.fuzz_hz:g} sends/s; "
          f"RSS from {warmup_s:.0f} s (after warm-up) to the end, medians of {window_s:.0f} s windows")
    print()
    print(f"{'process':<8} {'RSS base':>9} {'RSS end':>8} {'peak':>7} {'growth':>8} {'slope':>10} "
          f"{'threads':>9} {'fds':>9} {'CPU':>5}")
    growth: dict[str, dict] = {}
    for name, s in series.items():
        g = s.growth(warmup_s, t_end, window_s)
        growth[name] = g
        if not g:
            print(f"{name:<8} (too few samples)")
            continue
        print(f"{name:<8} {g['base_mb']:>6.1f} MB {g['end_mb']:>5.1f} MB {g['peak_mb']:>4.0f} MB "
              f"{g['growth_pct']:>+7.2f}% {g['slope_mb_h']:>+6.2f} MB/h {g['threads'][0]:>4}-{g['threads'][1]:<4} "
              f"{g['fds'][0]:>4}-{g['fds'][1]:<4} {g['cpu_pct']:>4.0f}%")
    print()
    stopped = out.stopped
    if stopped:
        print(f"sim loop: {stopped['sim_s']:.0f} sim s in {stopped['wall_s']:.0f} wall s ({stopped['speedup']:.2f}x), "
              f"deadline misses {stopped['misses']}/{stopped['ticks']} = "
              f"{100 * stopped['misses'] / max(stopped['ticks'], 1):.2f} %")
    phases = {"quiet (no peers)": [c for c in sim_clock if c[0] < 0],
              "soak after warm-up": [c for c in sim_clock if c[0] >= warmup_s]}
    miss_pct: dict[str, float] = {}
    for name, cs in phases.items():
        if len(cs) >= 2 and cs[-1][2] > cs[0][2]:
            ticks, misses = cs[-1][2] - cs[0][2], cs[-1][3] - cs[0][3]
            miss_pct[name] = 100 * misses / ticks
            print(f"  {name:<19} {cs[-1][0] - cs[0][0]:6.0f} s: {ticks / 240 / (cs[-1][0] - cs[0][0]):.3f}x, "
                  f"deadline misses {misses}/{ticks} = {miss_pct[name]:.2f} %")
    if len(miss_pct) == 2:
        q, w = miss_pct.values()
        print(f"  deadline misses soak / quiet: {w / q:.2f}" if q > 0 else "  quiet run missed no deadline")
    ended = missions.ended
    n_ok = sum(1 for m in ended if m.get("success"))
    unclean = [m for m in ended if not m.get("clean", False)]
    reasons: collections.Counter[str] = collections.Counter()
    for m in ended:
        for why in (m.get("failed") or {}).values():
            reasons[re.sub(r"\d+(\.\d+)?", "#", why)[:110]] += 1
        if m.get("error"):
            reasons[f"raised {m['error'][:100]}"] += 1
    durations = [m["duration_s"] for m in ended if "duration_s" in m]
    print(f"missions: {len(ended)} ended, {n_ok} succeeded, {len(ended) - n_ok} failed "
          f"({len(unclean)} not cleanly); {statistics.median(durations) if durations else 0:.0f} s median; "
          f"vehicle failures by reason:")
    for why, n in reasons.most_common(8):
        print(f"  {n:4d} x {why}")
    log_incomplete = [m["index"] for m in ended if m.get("log_incomplete")]
    if relay:
        up = relay["up_forwarded"] + relay["up_dropped"]
        down = relay["down_forwarded"] + relay["down_dropped"]
        print(f"relay: GCS->vehicles {up} datagrams, {100 * relay['up_dropped'] / max(up, 1):.2f} % dropped; "
              f"vehicles->GCS {down}, {100 * relay['down_dropped'] / max(down, 1):.2f} % dropped")
    if fuzz:
        print(f"fuzzer: {fuzz['udp_datagrams']} UDP datagrams ({fuzz['udp_bytes'] / 1e6:.1f} MB) from "
              f"{fuzz['udp_sources']} source ports, {fuzz['tcp_bytes'] / 1e6:.2f} MB over {fuzz['tcp_connections']} "
              f"TCP connections ({fuzz['tcp_refused']} refused); {fuzz['malformed']} malformed, {fuzz['garbage']} "
              f"random, {fuzz['hostile']} hostile valid, {fuzz['harmless']} harmless valid frames; "
              f"{fuzz['received_bytes'] / 1e6:.1f} MB came back")
    totals: collections.Counter[str] = collections.Counter()
    for d in out.drops.values():
        totals.update(d)
    print(f"sim drop counters (its last log line per vehicle, = SYS_STATUS.errors_comm): "
          f"{sum(totals.values())} in all: " + ", ".join(f"{k} {v}" for k, v in totals.most_common()))
    victim = max(out.drops, default=None)
    if victim is not None:
        print(f"  vehicle {victim} (hostile frames): {sum(out.drops[victim].values())}; flown vehicles: "
              f"{sum(sum(d.values()) for s, d in out.drops.items() if s != victim)}")
    gcs_log = workdir / "gcs.log"
    gcs_text = gcs_log.read_text(errors="replace") if gcs_log.exists() else ""
    gcs_tracebacks = gcs_text.count("Traceback (most recent call last)")
    if out.tracebacks:
        print(f"sim tracebacks: {len(out.tracebacks)}; the first:\n  " + "\n  ".join(out.tracebacks[0][:30]))
    if out.errors:
        print("sim error lines (first 5):\n  " + "\n  ".join(out.errors[:5]))
    # goals
    sim_g = growth.get("sim") or {}
    if not sim_g:
        problems.append("too few sim RSS samples to measure growth")
    elif sim_g["growth_pct"] > GOAL_RSS_GROWTH_PCT:
        problems.append(f"sim RSS grew {sim_g['growth_pct']:.2f} % (goal <= {GOAL_RSS_GROWTH_PCT:g} %)")
    if stopped is None:
        problems.append("the sim did not print its closing line (no clean stop)")
    if sim_status is None or not sim_status.get("ok"):
        problems.append("the sim did not answer the stop command")
    if unclean:
        problems.append(f"{len(unclean)} missions did not end cleanly: "
                        + "; ".join(m.get("error") or str(m.get("failed")) for m in unclean[:3]))
    if not missions.exited:
        problems.append("the ground station did not finish its last mission and exit")
    if not ended:
        problems.append("no mission ended")
    elif n_ok < MIN_SUCCESS_SHARE * len(ended):
        problems.append(f"only {n_ok} of {len(ended)} missions succeeded: the soak did not exercise what it should")
    if log_incomplete:
        problems.append(f"flight logs incomplete in missions {log_incomplete[:5]}")
    if out.tracebacks:
        problems.append(f"{len(out.tracebacks)} tracebacks in the sim's output")
    if gcs_tracebacks:
        problems.append(f"{gcs_tracebacks} tracebacks in the ground station's log")
    print()
    crashes = sum(1 for p in problems if "exited" in p or "hang" in p or "stood still" in p)
    print(f"goals: sim RSS growth {sim_g.get('growth_pct', float('nan')):+.2f} % (<= {GOAL_RSS_GROWTH_PCT:g} %), "
          f"crashes/hangs {crashes} (0), missions not ending cleanly {len(unclean)} (0), "
          f"tracebacks sim {len(out.tracebacks)} / gcs {gcs_tracebacks} (0): "
          + ("met" if not problems else "NOT met"))
    for p in problems:
        print(f"  - {p}")
    return not problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration-s", type=float, default=1800.0, help="how long to soak (wall seconds)")
    ap.add_argument("--vehicles", type=int, default=16, help="vehicles in the sim (the GCS flies all but the last)")
    ap.add_argument("--loss", type=float, default=0.05, help="share of datagrams the GCS relay drops each way")
    ap.add_argument("--seed", type=int, default=0, help="seeds the sim, the relay's losses and the fuzzer")
    ap.add_argument("--fuzz-hz", type=float, default=100.0, help="fuzzer sends per second")
    ap.add_argument("--sample-s", type=float, default=5.0, help="seconds between RSS samples")
    ap.add_argument("--quiet-s", type=float, default=30.0,
                    help="the sim alone first, for a deadline-miss baseline (at most a quarter of the run)")
    ap.add_argument("--warmup-s", type=float, default=180.0,
                    help="RSS growth is measured from here (at most a third of the run)")
    ap.add_argument("--keep", action="store_true", help="keep the work dir (gcs.log, mission files)")
    args = ap.parse_args(argv)
    if args.vehicles < 2:
        ap.error("--vehicles must be >= 2 (one is the fuzzer's victim)")
    if not 0.0 <= args.loss < 1.0:
        ap.error("--loss must be in [0, 1)")
    if args.duration_s < 30:
        ap.error("--duration-s must be >= 30")

    def on_term(*_):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, on_term)
    try:
        return run(args)
    except KeyboardInterrupt:
        print("soak: interrupted; every process it started has been stopped", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
