"""Control-quality benchmark: hover hold, 1 m/s velocity step and 1 m position step, per vehicle model.

    .venv/bin/python bench/control_quality.py [--models crazyflie2x,quad_x500] [--out bench/out]

Flies the full loop (PyBullet world + autopilot in GUIDED) at 240 Hz and prints one table; writes a PNG
per model to the output directory. Goals: hover RMS <= 1 cm (ideal sensors, no wind); velocity step
overshoot <= 10 %, steady-state error <= 0.02 m/s, altitude held within 5 cm.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from autopilot.modes import LandedState, Mode  # noqa: E402
from sitl_runner.swarm import SimSwarm  # noqa: E402

HOLD_POINT = np.array([0.0, 0.0, 1.0])
SETTLE_S = 5.0
HOVER_S = 10.0
STEP_S = 8.0
GOALS = {"hover_rms_ideal_m": 0.01, "vel_overshoot": 0.10, "vel_sse_m_s": 0.02, "vel_alt_dev_m": 0.05}


@dataclass
class Result:
    model: str
    metrics: dict[str, float] = field(default_factory=dict)
    traces: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)


def windy_scenario(out_dir: Path) -> Path:
    """Open field, steady 2 m/s wind from the west plus 0.5 m/s gusts, realistic sensors."""
    path = out_dir / "windy.yaml"
    path.write_text(yaml.safe_dump({
        "name": "windy", "arena": {"min": [-50, -50, 0], "max": [50, 50, 30]},
        "wind": {"steady_m_s": [2.0, 0.0, 0.0], "gust_std_m_s": 0.5, "gust_tau_s": 2.0},
        "sensor_preset": "realistic"}))
    return path


def airborne(model: str, scenario: str | Path = "empty", seed: int = 0) -> SimSwarm:
    """A swarm of one, armed, taken off and holding HOLD_POINT after SETTLE_S."""
    s = SimSwarm(1, scenario=scenario, model=model, seed=seed)
    v = s.vehicles[0]
    v.set_mode(Mode.GUIDED)
    ok, why = v.arm()
    if not ok:
        raise RuntimeError(why)
    v.takeoff(float(HOLD_POINT[2]))
    s.run_for(10.0, until=lambda: v.landed_state == LandedState.IN_AIR)
    v.guided_position(HOLD_POINT.tolist())
    s.run_for(SETTLE_S)
    return s


def record(s: SimSwarm, seconds: float, each_tick=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step `seconds`, returning time, true position and true velocity per tick."""
    n = int(round(seconds * s.world.physics_hz))
    t, pos, vel = np.empty(n), np.empty((n, 3)), np.empty((n, 3))
    t0 = s.time_s
    for k in range(n):
        if each_tick is not None:
            each_tick(k)
        s.step()
        t[k] = s.time_s - t0
        pos[k] = s.world.state.pos_m[0]
        vel[k] = s.world.state.vel_m_s[0]
    return t, pos, vel


def hover(model: str, scenario: str | Path, res: Result, key: str) -> None:
    with airborne(model, scenario) as s:
        t, pos, _ = record(s, HOVER_S)
    err = pos - HOLD_POINT
    res.metrics[f"hover_rms_{key}_m"] = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    res.metrics[f"hover_max_{key}_m"] = float(np.max(np.linalg.norm(err, axis=1)))
    res.traces[f"hover_{key}"] = (t, err)


def velocity_step(model: str, res: Result) -> None:
    with airborne(model) as s:
        v = s.vehicles[0]
        z0 = float(s.world.state.pos_m[0, 2])

        def renew(k: int) -> None:
            if k % 120 == 0:                   # renewed at 2 Hz, well inside GUID_TIMEOUT
                v.guided_velocity([1.0, 0.0, 0.0])

        t, pos, vel = record(s, STEP_S, renew)
    vx = vel[:, 0]
    tail = t >= STEP_S - 2.0
    res.metrics["vel_overshoot"] = float(max(vx.max() - 1.0, 0.0))
    res.metrics["vel_sse_m_s"] = float(abs(vx[tail].mean() - 1.0))
    res.metrics["vel_rise_s"] = float(t[np.argmax(vx >= 0.9)])
    res.metrics["vel_alt_dev_m"] = float(np.max(np.abs(pos[:, 2] - z0)))
    res.metrics["vel_cross_dev_m"] = float(np.max(np.abs(pos[:, 1])))
    res.traces["vel_step"] = (t, np.stack([vx, pos[:, 2] - z0], axis=1))


def position_step(model: str, res: Result, band_m: float = 0.02) -> None:
    with airborne(model) as s:
        target = HOLD_POINT + [1.0, 0.0, 0.0]
        s.vehicles[0].guided_position(target.tolist())
        t, pos, _ = record(s, STEP_S)
    x = pos[:, 0]
    res.metrics["pos_overshoot"] = float(max(x.max() - target[0], 0.0))
    outside = np.nonzero(np.abs(x - target[0]) > band_m)[0]
    res.metrics["pos_settle_s"] = float(t[outside[-1]]) if outside.size else 0.0
    res.metrics["pos_alt_dev_m"] = float(np.max(np.abs(pos[:, 2] - target[2])))
    res.traces["pos_step"] = (t, np.stack([x, pos[:, 2]], axis=1))


def run_model(model: str, out_dir: Path) -> Result:
    res = Result(model)
    hover(model, "empty", res, "ideal")
    hover(model, windy_scenario(out_dir), res, "windy")
    velocity_step(model, res)
    position_step(model, res)
    return res


def plot(res: Result, out_dir: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    for key, a in (("hover_ideal", ax[0, 0]), ("hover_windy", ax[0, 1])):
        t, err = res.traces[key]
        for k, name in enumerate("xyz"):
            a.plot(t, err[:, k] * 100, label=f"{name} error")
        rms = res.metrics[f"{key.replace('hover_', 'hover_rms_')}_m"] * 100
        a.set(title=f"hover hold, {key.split('_')[1]} (RMS {rms:.2f} cm)", xlabel="s", ylabel="cm")
        a.legend()
    t, tr = res.traces["vel_step"]
    ax[1, 0].plot(t, tr[:, 0], label="vx (m/s)")
    ax[1, 0].plot(t, tr[:, 1] * 10, label="z - z0 (dm)")
    ax[1, 0].axhline(1.0, color="k", lw=0.5)
    ax[1, 0].set(title="1 m/s velocity step (GUIDED)", xlabel="s")
    ax[1, 0].legend()
    t, tr = res.traces["pos_step"]
    ax[1, 1].plot(t, tr[:, 0], label="x (m)")
    ax[1, 1].plot(t, tr[:, 1], label="z (m)")
    ax[1, 1].axhline(1.0, color="k", lw=0.5)
    ax[1, 1].set(title="1 m position step (GUIDED)", xlabel="s")
    ax[1, 1].legend()
    fig.suptitle(f"control quality: {res.model}")
    fig.tight_layout()
    path = out_dir / f"control_{res.model}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


ROWS = [
    ("hover RMS, ideal, no wind", "hover_rms_ideal_m", 100, "cm", "<= 1 cm"),
    ("hover max, ideal, no wind", "hover_max_ideal_m", 100, "cm", ""),
    ("hover RMS, realistic, wind 2 m/s + gusts", "hover_rms_windy_m", 100, "cm", "report"),
    ("hover max, realistic, wind 2 m/s + gusts", "hover_max_windy_m", 100, "cm", ""),
    ("vel step overshoot", "vel_overshoot", 100, "%", "<= 10 %"),
    ("vel step steady-state error", "vel_sse_m_s", 1, "m/s", "<= 0.02"),
    ("vel step rise time to 90 %", "vel_rise_s", 1, "s", ""),
    ("vel step altitude deviation", "vel_alt_dev_m", 100, "cm", "<= 5 cm"),
    ("pos step overshoot", "pos_overshoot", 100, "cm", ""),
    ("pos step settling time (2 cm band)", "pos_settle_s", 1, "s", ""),
    ("pos step altitude deviation", "pos_alt_dev_m", 100, "cm", ""),
]


def table(results: list[Result]) -> str:
    head = f"| metric | {' | '.join(r.model for r in results)} | goal |"
    lines = [head, "|" + "---|" * (len(results) + 2)]
    for label, key, scale, unit, goal in ROWS:
        cells = []
        for r in results:
            val = r.metrics[key] * scale
            ok = "" if key not in GOALS else (" ✓" if r.metrics[key] <= GOALS[key] else " ✗")
            cells.append(f"{val:.3f} {unit}{ok}" if unit == "m/s" else f"{val:.2f} {unit}{ok}")
        lines.append(f"| {label} | {' | '.join(cells)} | {goal} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", default="crazyflie2x,quad_x500")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "out")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = [run_model(m, args.out) for m in args.models.split(",") if m]
    for r in results:
        print(f"wrote {plot(r, args.out)}")
    print(table(results))
    failed = [(r.model, k) for r in results for k, lim in GOALS.items() if r.metrics[k] > lim]
    if failed:
        print("goals missed: " + ", ".join(f"{m}:{k}" for m, k in failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
