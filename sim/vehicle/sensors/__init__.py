"""The vehicle's sensor suite: :mod:`.suite` runs the realism models for the runtime.

The models themselves (estimate, cable encoder, ESC, actuators, wind, and their noise, rate
and latency processes) are pure math in :mod:`quadpayload.sim.plant.sensing`, where the
bridge's campaigns fly them too; the modules of the same names here re-export them so the
vehicle's import paths hold.
"""
