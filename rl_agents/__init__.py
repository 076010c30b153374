"""rl_agents: gymnasium / PettingZoo tasks on the flight core, observations, baselines and MAPPO.

Importing the package registers the single-agent tasks with gymnasium (``gymnasium.make("swarm/Goto-v0")``);
the multi-agent ones are PettingZoo ParallelEnvs made by `rl_agents.registry.make_parallel_env`. Nothing heavy
is imported here: the simulator loads when an env is made.
"""

from __future__ import annotations

SINGLE_AGENT_TASKS = ("hover", "goto", "source_seek")
MULTI_AGENT_TASKS = ("waypoints", "follow_leader", "swap", "obstacle_pair", "moving_target", "formation")
ENV_VERSION = 0


def env_id(task: str) -> str:
    """'source_seek' -> 'swarm/SourceSeek-v0'."""
    return f"swarm/{''.join(part.capitalize() for part in task.split('_'))}-v{ENV_VERSION}"


ENV_IDS = {env_id(t): t for t in SINGLE_AGENT_TASKS + MULTI_AGENT_TASKS}


def _register_gymnasium() -> None:
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:   # gymnasium is a dependency; stay importable without it all the same
        return
    for task in SINGLE_AGENT_TASKS:
        if env_id(task) not in registry:
            register(id=env_id(task), entry_point="rl_agents.envs.single:SwarmGymEnv", kwargs={"task": task})


_register_gymnasium()
