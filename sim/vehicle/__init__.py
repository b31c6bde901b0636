"""The stand-in for hardware: a PX4-like flight controller around the plant.

Modes, arming, failsafes, the parameter server, telemetry streams, MAVLink/CAN endpoints
and clocks. Only the ``quadpayload sim`` command starts it; the bridge never imports it.
"""
