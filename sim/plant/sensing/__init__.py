"""What a real airframe measures instead of telling: sensor, actuator and wind models.

Pure math on the vehicle's clock, shared by the simulated vehicle
(:mod:`quadpayload.sim.vehicle.sensors.suite` runs them for its telemetry) and the bridge's
campaigns (:mod:`quadpayload.bridge.analysis.sensed_loop` flies them in process), so both
mean the same sensors. One module per model, each a small class with its parameters
(:class:`.realism.Realism`, from the ``SIM_*`` parameters) and its own noise stream:
:mod:`.estimate` (EKF2-like estimate and IMU), :mod:`.cable_encoder` (CABLE_SENSOR),
:mod:`.esc` (ESC_STATUS, esc.Status), :mod:`.actuators` (command quantization, coefficient
error; the rotor lag is the integrator's), :mod:`.wind` (mean wind + Dryden turbulence, drag),
built on :mod:`.processes` (white noise, random walk, rate, latency); :mod:`.truth` derives
what they read from the plant's state.
"""
