"""Flying a vehicle: the MAVLink connection, telemetry, motor outputs (MAVLink, CAN), the
flight state machine, missions, the gains cache and the flight logs."""
