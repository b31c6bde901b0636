"""The plant: the paper's 8-DOF model, its compiled kernels, integration, the hybrid cable.

A shared floor: both the simulated vehicle and the companion bridge import it. It holds
physics and math only (no sockets, files or clocks).
"""
