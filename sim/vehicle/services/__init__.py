"""The vehicle's MAVLink services, one module each (as MAVSDK splits its plugins).

Each service is a small class built with the vehicle (:class:`quadpayload.sim.vehicle.
runtime.VehicleRuntime`) and exposes :meth:`handlers`: message type -> handler(msg, channel).
The runtime dispatches every incoming message through the union of these tables; motor
commands are not a service (they are the loop's own input).
"""
