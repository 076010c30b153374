"""rl_agents: gymnasium / PettingZoo tasks on the flight core, observations, baselines and MAPPO.

Importing the package registers the single-agent tasks with gymnasium (``gymnasium.make("swarm/Goto-v0")``);
the multi-agent ones are PettingZoo ParallelEnvs made by `rl_agents.registry.make_parallel_env`. Nothing heavy
is imported here (the task catalog imports no simulator): the simulator loads when an env is made.
"""

from __future__ import annotations

from rl_agents.tasks.catalog import ENV_IDS, ENV_VERSION, MULTI_AGENT_TASKS, SINGLE_AGENT_TASKS, env_id

__all__ = ["ENV_IDS", "ENV_VERSION", "MULTI_AGENT_TASKS", "SINGLE_AGENT_TASKS", "env_id"]


def _register_gymnasium() -> None:
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:   # gymnasium is a dependency; stay importable without it all the same
        return
    for task in SINGLE_AGENT_TASKS:
        if env_id(task) not in registry:
            register(id=env_id(task), entry_point="rl_agents.envs.single:SwarmGymEnv", kwargs={"task": task})


_register_gymnasium()
