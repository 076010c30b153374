"""Command-line interface: `swarm SUBCOMMAND`."""
