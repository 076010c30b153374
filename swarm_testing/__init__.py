"""Testing your code against swarm-sitl: `SwarmSim` (a simulator in a thread, usable as a context manager)
and the `swarm_sim` pytest fixture factory (swarm_testing.pytest_plugin, loaded through the package's
pytest11 entry point). See docs/testing-your-code.md."""

from swarm_testing.sim import SimError, SwarmSim, VehicleInfo, WaitTimeout
from swarm_testing.tap import StatusText

__all__ = ["SimError", "StatusText", "SwarmSim", "VehicleInfo", "WaitTimeout"]
