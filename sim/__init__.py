"""The stand-in for hardware: plant model, integration and (later) the simulated vehicle.

``sim`` never imports ``bridge``.
"""
