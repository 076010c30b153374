"""The MAVLink face of the autopilot: one `VehicleEndpoint` per vehicle speaking ArduCopter's dialect."""
