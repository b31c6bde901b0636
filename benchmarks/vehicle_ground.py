"""Takeoff and landing of the vehicle logic on the hybrid physics, no sockets: prints the
lift-off swing against docs/ground.md's bound, the takeoff and landing times, and how far
beside the payload the quad lands, for payload offsets 0 to 0.2 m (spawn landed, takeoff to
2 m, hold 10 s, land). Run: .venv/bin/python benchmarks/vehicle_ground.py
"""

import math

from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe, read_params
from quadpayload.sim.plant.model import Plant
from quadpayload.sim.vehicle.flight_controller import FlightController, Mode, Spawn
from quadpayload.sim.vehicle.hold import design_hold_gain
from quadpayload.sim.vehicle.physics import Physics

pf = read_params(DEFAULT_PARAMS_PATH).params
af = Airframe.from_params(pf)
plant = Plant.from_airframe(af)
gain = design_hold_gain(plant)
for off in (0.0, 0.05, 0.1, 0.2):
    sp = Spawn(payload_offset_m=(off, 0.0))
    ph = Physics(plant, sp, 1e-3)
    fc = FlightController(gain, af.omega_max_rad_s, af.model_order, pf, ph.x.copy(), sp)
    fc.arm_disarm(True, False, 0.0)
    fc.takeoff(2.0, ph.x, 0.0)
    maxswing = 0
    lifted = None
    done = None
    landed = None
    disarm = None
    for k in range(int(40 / 0.004)):
        t = k * 0.004
        if done is not None and abs(t - (done + 10)) < 1e-9:
            fc.set_mode(Mode.LAND, ph.x, t)
        fc.update(t, ph.x)
        u = fc.rotor_command(ph.x, 0.004, ph.contact())
        ph.step(u, 4)
        it = ph.integrator
        if ph.landed and not fc.on_ground:
            fc.touch_down(t)
        elif not ph.landed and fc.on_ground:
            fc.lift_off()
        if lifted is None and not it.payload_on_ground:
            lifted = t
        if lifted is not None and t - lifted < 3:
            maxswing = max(maxswing, it.swing_angle_rad)
        for e in fc.drain_events():
            if e.text == "Takeoff complete":
                done = t
            if e.text == "Landing detected":
                landed = t
            if e.text.startswith("Disarmed by landing"):
                disarm = t
    q, p = it.quad_position_m, it.payload_position_m
    bound = math.degrees(math.asin(off / 0.5)) + 0.5
    beside = math.hypot(*(q[:2] - p[:2]))
    print(
        f"offset {off:.2f} m: lift-off {lifted:.2f} s, peak swing {math.degrees(maxswing):.2f} deg"
        f" (bound {bound:.2f}), takeoff complete {done:.2f} s, landed {landed - done - 10:.2f} s"
        f" after LAND, quad {beside:.3f} m beside the payload, disarmed {disarm is not None}"
    )
