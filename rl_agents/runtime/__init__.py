"""The policy runtime: what flying a trained policy needs outside training, and nothing of the simulator.

* `observations`: the one observation function (the env and the planner both call it) and its spec.
* `meta`: `PolicyMeta`, a checkpoint's typed description of its policy; `PolicyError`.
* `policy`: `Policy` and `load_policy` (torch imported on load); `checkpoint`: reading checkpoint files.
* `features`: `StepContext` and `TaskFeatures`, a task's features on one step of states; `StartLayout`.
* `tasks`: a policy's task features and start layout, from its metadata and the task definitions.
* `options`: typed options (``--option KEY=VALUE`` checked against dataclass field types).

Layer rule (tests/test_layers_runtime.py): this package imports numpy, torch, `frames` and the task definitions
(`rl_agents.tasks`, which import no simulator at module level); never `sitl`, `sitl_runner`, `autopilot` or
PyBullet. `ground_station` flies policies through it.
"""
