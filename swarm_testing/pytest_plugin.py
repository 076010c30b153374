"""The swarm-sitl pytest plugin: the `swarm_sim` fixture factory.

Installed with the package (entry point `pytest11`), so any test can ask for it:

    def test_my_gcs(swarm_sim):
        sim = swarm_sim(vehicles=3, scenario="room", params={"FS_GCS_ENABLE": 1}, speedup=2)
        my_gcs.connect(sim.vehicle(1).pymavlink)
        sim.wait(lambda s: s.armed, timeout_sim_s=5, sysid=1)

Each call starts a `swarm_testing.SwarmSim` on ports of its own; all are stopped when the test ends, and
their summary (clock, loop statistics, every vehicle's last state) is added to the report of a failed test.
The simulator is imported on first use only, so the plugin costs nothing to pytest runs that do not use it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from swarm_testing.sim import SwarmSim


@pytest.fixture
def swarm_sim(request: pytest.FixtureRequest) -> Iterator[Callable[..., SwarmSim]]:
    """`swarm_sim(vehicles=1, scenario="empty", frame="crazyflie2x", seed=0, params=None, speedup=1.0,
    pace="wall", **more)` -> a running SwarmSim (see swarm_testing.sim for every option)."""
    from swarm_testing.sim import SwarmSim

    made: list[SwarmSim] = []

    def make(vehicles: int = 1, scenario: str = "empty", **kwargs: Any) -> SwarmSim:
        sim = SwarmSim(vehicles, scenario, **kwargs)
        made.append(sim)
        return sim

    yield make
    for i, sim in enumerate(made):
        try:
            request.node.add_report_section("teardown", f"swarm_sim {i + 1}", sim.summary())
        finally:
            sim.stop()
