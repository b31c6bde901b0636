"""The simulated side: the plant (:mod:`quadpayload.sim.plant`), the wire formats
(:mod:`quadpayload.sim.wire`), both shared with the bridge, and the simulated vehicle
(:mod:`quadpayload.sim.vehicle`).

``sim`` never imports ``bridge``.
"""
