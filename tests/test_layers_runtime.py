"""Layer rules of the policy runtime, checked on `sys.modules` of fresh interpreters.

* The planner (and everything it uses of a policy: loading, task features, start layouts, observations) imports
  neither the simulator (`sitl`, `sitl_runner`, PyBullet) nor the autopilot.
* (`swarm sim` never importing torch is checked in tests/test_layers.py.)
* Name look-ups import no environments: `rl_agents.envs.*` do not import the registry, the Ray backend does not
  import the backend chooser.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SIMULATOR = ("sitl", "sitl_runner", "autopilot", "pybullet")


def _run(code: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def test_importing_the_planner_loads_no_simulator() -> None:
    code = ("import ground_station.planner; import sys; assert 'pybullet' not in sys.modules and not any("
            "m == 'sitl' or m.startswith('sitl.') for m in sys.modules)")
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr


def test_flying_every_shipped_policy_needs_no_simulator() -> None:
    """Load each shipped checkpoint, build its task features, start layout and one observation and action, as the
    planner does on telemetry; the process must not have imported any simulator or autopilot module."""
    proc = _run("""
        import json, sys
        from pathlib import Path
        import numpy as np
        from ground_station.cooperative import swap_layout
        from rl_agents.runtime.features import StepContext
        from rl_agents.runtime.observations import build_observations, obstacle_array
        from rl_agents.runtime.policy import load_policy
        from rl_agents.runtime.tasks import task_features

        PILLAR = obstacle_array([{"kind": "cylinder", "pos_m": (0.8, 0.2, 1.5), "radius_m": 0.25, "height_m": 3.0}])
        flown = {}
        for path in sorted(Path(sys.argv[1]).glob("*.pt")):
            policy = load_policy(path)
            n = int(policy.meta.task_options["n_agents"])
            features = task_features(policy.meta, n)
            rng = np.random.default_rng(0)
            pos, vel = rng.uniform(-1, 1, (1, n, 3)) + [0, 0, 1.5], np.zeros((1, n, 3))
            ctx = StepContext(pos=pos, vel=vel, rot=np.broadcast_to(np.eye(3), (1, n, 3, 3)),
                              rates=np.zeros((1, n, 3)), alive=np.ones((1, n), bool), t=np.zeros(1),
                              dt=1 / policy.policy_hz, actions=np.zeros((1, n, policy.act_dim)),
                              ranges=np.full((1, n, 6), 2.0))
            extra = features.extra_obs(ctx)
            if extra is None and policy.spec.config.extra_dim:
                # episode-state extras (waypoints: the next waypoint and the progress) come from the mission,
                # not from telemetry: the planner would fill them in; zeros here
                extra = np.zeros((1, n, policy.spec.config.extra_dim))
            obs = build_observations(policy.spec, pos, vel, goal=np.zeros((1, n, 3)), goal_vel=vel, alive=ctx.alive,
                                     ranges=ctx.ranges[..., :4], extra=extra, rot=ctx.rot, body_rates=ctx.rates,
                                     obstacles=PILLAR)[0]
            actions = policy.act(obs)
            assert actions.shape == (n, policy.act_dim) and np.all(np.abs(actions) <= 1)
            if policy.task == "swap":
                starts, goals = swap_layout(policy, n, seed=3)
                assert starts.shape == goals.shape == (n, 3)
            flown[path.name] = [policy.task, features.names()]
        loaded = sorted({m.split(".")[0] for m in sys.modules} & set(sys.argv[2].split(",")))
        print(json.dumps({"flown": flown, "loaded": loaded}))
    """, str(REPO / "rl_agents" / "policies"), ",".join(SIMULATOR))
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["loaded"] == [], report
    assert {"goto.pt", "swap_4.pt", "source_seek.pt", "formation_4.pt"} <= set(report["flown"])
    assert len(report["flown"]["source_seek.pt"][1]) == 10          # yaw_to_travel: heading + 4 world-frame rays
    assert report["flown"]["swap_4.pt"][1] == []


def test_name_lookups_import_no_environments() -> None:
    proc = _run("""
        import sys
        import rl_agents.envs.single, rl_agents.envs.parallel, rl_agents.envs.vec
        assert "rl_agents.registry" not in sys.modules, "an env imports the registry"
        import rl_agents.tasks.catalog
        import rl_agents.mappo.ray_backend
        assert "rl_agents.mappo.backends" not in sys.modules, "ray_backend imports the backend chooser"
    """)
    assert proc.returncode == 0, proc.stderr
    proc = _run("""
        import sys
        import rl_agents, rl_agents.tasks.catalog, rl_agents.mappo.backends
        bad = sorted(m for m in sys.modules if m.split(".")[0] in ("sitl", "sitl_runner", "autopilot", "pybullet",
                                                                    "torch", "ray") or m == "rl_agents.envs.sim")
        assert not bad, bad
    """)
    assert proc.returncode == 0, proc.stderr
