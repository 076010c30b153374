"""The observation function lives in the policy runtime, `rl_agents.runtime.observations`; this name stays for
existing imports."""

from rl_agents.runtime.observations import (  # noqa: F401
    OBS_BOUND,
    OBS_FORMAT_VERSION,
    OBSTACLE_BOX,
    OBSTACLE_COLS,
    OBSTACLE_CYLINDER,
    OBSTACLE_SPHERE,
    ObservationConfig,
    ObservationSpec,
    build_observations,
    nearest_neighbors,
    nearest_obstacle_points,
    obstacle_array,
)
