"""The vehicle's kernel warm-up covers the flight it starts: after ``warm_up_kernels`` a ground
spawn taking off, lifting its payload (slack, then taut again) and flying on loads no compiled
kernel it had not loaded yet. A kernel loaded late stalls that tick of a real-time flight
(about 0.1 s from the cache, seconds to compile on a fresh install): this is judged by the
kernels numba has loaded, not by timing a tick."""

from __future__ import annotations

import subprocess
import sys
import textwrap

_PROBE = textwrap.dedent(
    """
    import sys
    import numba
    from quadpayload.firmware_params import DEFAULT_PARAMS_PATH, Airframe
    from quadpayload.sim.plant.model import Plant, hover
    from quadpayload.sim.plant.state import ZP
    from quadpayload.sim.vehicle.flight_controller import Spawn
    from quadpayload.sim.vehicle import physics as ph

    def loaded():
        out = {}
        for name, mod in list(sys.modules.items()):
            if name.startswith("quadpayload"):
                for key, v in list(vars(mod).items()):
                    if isinstance(v, numba.core.registry.CPUDispatcher):
                        out[f"{name}.{key}"] = len(v.signatures)
        return out

    plant = Plant.from_airframe(Airframe.from_file(DEFAULT_PARAMS_PATH))
    h = hover(plant)
    ph.warm_up_kernels(plant, h.x0, 1e-3, 4)
    before = loaded()
    p = ph.Physics(plant, Spawn(kind="landed", payload_offset_m=(0.1, 0.0)), 1e-3)
    z0 = float(p.x[ZP])
    for _ in range(3000):  # 3 s: lift-off, pickup, climb
        p.step(h.u0 * 1.2, 1)
    after = loaded()
    print(float(p.x[ZP]) - z0)
    print(sorted(k for k, n in after.items() if n != before.get(k, 0)))
    """
)


def test_after_the_warm_up_a_payload_pickup_loads_no_new_kernel():
    # a fresh process: the kernels this test suite loaded before must not count
    res = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                         timeout=600)  # fmt: skip
    assert res.returncode == 0, res.stderr
    climbed, late = res.stdout.strip().splitlines()[-2:]
    assert float(climbed) > 0.5, "the payload was not lifted: the probe missed the pickup"
    assert late == "[]", f"loaded after the warm-up: {late}"
