"""rl_agents package."""
