"""Errors a user's own input causes in rl_agents (a task, env or MAPPO option with a bad value)."""

from __future__ import annotations


class OptionError(ValueError):
    """An option was refused; the message names the option and what it may be."""

    user_error = True      # swarm_cli prints it as one line, exit 2
