"""What the simulated vehicle measures instead of telling: sensor, actuator and wind models.

One module per model, each a small class with its parameters (:class:`.realism.Realism`,
from the ``SIM_*`` parameters) and its own noise stream: :mod:`.estimate` (EKF2-like
estimate and IMU), :mod:`.cable_encoder` (CABLE_SENSOR), :mod:`.esc` (ESC_STATUS, esc.Status),
:mod:`.actuators` (command quantization, coefficient error; the rotor lag is the integrator's),
:mod:`.wind` (mean wind + Dryden turbulence, drag), built on :mod:`.processes` (white noise,
random walk, rate, latency). :mod:`.suite` ties them together for the runtime.
"""
