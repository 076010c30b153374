"""swarm_cli package."""
