"""The SITL runner: wires the simulated world (`sitl`) to the flight software (`autopilot`) and owns
the clock. `SimSwarm` runs them in-process; `swarm sim` adds a MAVLink endpoint per vehicle."""
