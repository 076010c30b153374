"""Testing your code against swarm-sitl: `SwarmSim` (a simulator in a thread, usable as a context manager)
and the `swarm_sim` pytest fixture factory (swarm_testing.pytest_plugin, loaded through the package's
pytest11 entry point). See docs/testing-your-code.md.

The names below are imported on first use (PEP 562), so that importing the plugin, which every pytest run
does once the package is installed, loads neither the simulator nor PyBullet."""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from swarm_testing.sim import SimError, SwarmSim, VehicleInfo, WaitTimeout
    from swarm_testing.tap import StatusText

_WHERE = {"SimError": "swarm_testing.sim", "SwarmSim": "swarm_testing.sim", "VehicleInfo": "swarm_testing.sim",
          "WaitTimeout": "swarm_testing.sim", "StatusText": "swarm_testing.tap"}
__all__ = ["SimError", "StatusText", "SwarmSim", "VehicleInfo", "WaitTimeout"]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'swarm_testing' has no attribute {name!r}")
