"""The generated dynamics are reproducible from the symbolic derivation, and the derivation's
generalized forces equal the paper's literal eq. (6) with its rotor forces."""

from __future__ import annotations

import numpy as np
import pytest

sp = pytest.importorskip("sympy")

from quadpayload.sim.plant import derivation  # noqa: E402


def test_generated_module_is_what_the_derivation_produces():
    assert derivation.GENERATED_PATH.read_text() == derivation.generate_source(), (
        "sim/plant/_dynamics_generated.py is stale: "
        "run `python -m quadpayload.sim.plant.derivation`"
    )


def test_wrench_form_equals_the_literal_virtual_work_of_the_paper_forces():
    s = derivation.make_symbols()
    kF, kM, LQ = sp.symbols("kF kM LQ", positive=True)
    w = list(sp.symbols("w1:5", real=True))
    Q_paper = derivation.paper_generalized_forces(s, kF, kM, LQ, w)
    # Body wrench of the same forces (thrust + eq. 4 horizontal forces at the eq. 5 hubs).
    w2 = [wi**2 for wi in w]
    F = sp.Matrix([kM * (w2[1] - w2[3]), kM * (w2[0] - w2[2]), kF * sum(w2)])
    tau = sp.Matrix(
        [
            LQ * kF * (w2[1] - w2[3]),
            LQ * kF * (w2[2] - w2[0]),
            LQ * kM * (w2[0] - w2[1] + w2[2] - w2[3]),
        ]
    )
    Q_wrench = derivation.wrench_generalized_forces(s).subs(
        {**dict(zip(s.wrench, [*F, *tau], strict=True)), **{e: 0 for e in s.ext}}
    )
    args = [*s.q, kF, kM, LQ, *w, *s.params]
    f_paper = sp.lambdify(args, Q_paper, "numpy")
    f_wrench = sp.lambdify(args, Q_wrench, "numpy")
    rng = np.random.default_rng(3)
    for _ in range(50):
        vals = [
            *rng.uniform(-2, 2, 8),
            3e-6,
            1.1e-7,
            0.17,
            *rng.uniform(0, 1000, 4),
            *rng.uniform(0.1, 1, 7),
        ]
        np.testing.assert_allclose(f_paper(*vals), f_wrench(*vals), rtol=1e-10, atol=1e-14)
