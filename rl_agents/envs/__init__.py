"""Environments on the flight core: the packed simulator (`sim`), the episode engine (`core`) and its wrappers:
`vec.SwarmVecEnv` (MAPPO's VecMAEnv), `parallel.SwarmParallelEnv` (PettingZoo), `single.SwarmGymEnv` (gymnasium).
Make them through `rl_agents.registry`."""
