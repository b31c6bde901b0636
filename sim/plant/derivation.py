"""Symbolic derivation of the plant model from the paper's Lagrangian (eq. 2) and
virtual work (eq. 6), and generation of ``sim/plant/_dynamics_generated.py``.

Run ``python -m quadpayload.sim.plant.derivation`` to regenerate the module; a test checks that the
file in the repository is what this derivation produces. sympy is needed only here.

The generalized forces are taken in the virtual-work form with the forces held fixed,
``Q_i = sum_j F_j . d(xi_j)/d(q_i)`` (PAPER_NOTES.md). Because every rotor force acts on the
quad's rigid body, that sum equals ``J_Q^T R F_b + [0; W^T tau_b]`` where ``F_b`` and
``tau_b`` are the body-frame net force and moment about the quad's centre and ``W`` maps
Euler-angle rates to body rates; the generated code takes that body wrench, so any rotor
geometry (given by the airframe's mixer) uses the same kernel. :func:`paper_generalized_forces`
gives the literal sum of eq. (6) with the paper's forces (eq. 4, 5) so the two can be compared.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import sympy as sp

from quadpayload.sim.plant.state import ALPHA, N_STATES, PHI, STATE_NAMES

GENERATED_PATH = Path(__file__).with_name("_dynamics_generated.py")


@dataclass
class Symbols:
    q: list[sp.Symbol]
    qd: list[sp.Symbol]
    params: list[sp.Symbol]  # mP, mQ, Lr, g, Ix, Iy, Iz
    wrench: list[sp.Symbol]  # Fx, Fy, Fz, tx, ty, tz (FLU body frame)
    ext: list[sp.Symbol]  # external force on the payload, world frame


def make_symbols() -> Symbols:
    q = list(sp.symbols("xP yP zP alpha beta phi theta psi", real=True))
    qd = list(sp.symbols("dxP dyP dzP dalpha dbeta dphi dtheta dpsi", real=True))
    params = list(sp.symbols("mP mQ Lr g Ix Iy Iz", positive=True))
    wrench = list(sp.symbols("Fx Fy Fz tx ty tz", real=True))
    ext = list(sp.symbols("Ex Ey Ez", real=True))
    return Symbols(q, qd, params, wrench, ext)


def rotation(phi: sp.Expr, theta: sp.Expr, psi: sp.Expr) -> sp.Matrix:
    """Body-to-world rotation for Z-Y-X Euler angles: columns are e1, e2, e3 in S_e."""
    rx = sp.Matrix([[1, 0, 0], [0, sp.cos(phi), -sp.sin(phi)], [0, sp.sin(phi), sp.cos(phi)]])
    ry = sp.Matrix(
        [[sp.cos(theta), 0, sp.sin(theta)], [0, 1, 0], [-sp.sin(theta), 0, sp.cos(theta)]]
    )
    rz = sp.Matrix([[sp.cos(psi), -sp.sin(psi), 0], [sp.sin(psi), sp.cos(psi), 0], [0, 0, 1]])
    return rz * ry * rx


def euler_rate_matrix(phi: sp.Expr, theta: sp.Expr) -> sp.Matrix:
    """W of eq. (1): body rates Omega = W [phi', theta', psi']."""
    return sp.Matrix(
        [
            [1, 0, -sp.sin(theta)],
            [0, sp.cos(phi), sp.sin(phi) * sp.cos(theta)],
            [0, -sp.sin(phi), sp.cos(phi) * sp.cos(theta)],
        ]
    )


def kinematics(s: Symbols):
    """xi_P, xi_Q (world), rho, rotation R and W, all as functions of q."""
    xP, yP, zP, a, b, phi, th, psi = s.q
    _, _, Lr, _, _, _, _ = s.params
    rho = sp.Matrix([-sp.sin(b), -sp.cos(a) * sp.cos(b), sp.sin(a) * sp.cos(b)])
    xi_p = sp.Matrix([xP, yP, zP])
    xi_q = xi_p + Lr * rho
    return xi_p, xi_q, rho, rotation(phi, th, psi), euler_rate_matrix(phi, th)


def lagrangian_terms(s: Symbols):
    """Return (M, h) with M(q) q'' + h(q, q') = 0 the unforced Euler-Lagrange equations,
    plus the kinetic and potential energies."""
    mP, mQ, Lr, g, Ix, Iy, Iz = s.params
    xi_p, xi_q, _, _, W = kinematics(s)
    q, qd = sp.Matrix(s.q), sp.Matrix(s.qd)
    v_p = xi_p.jacobian(q) * qd
    v_q = xi_q.jacobian(q) * qd
    omega = W * sp.Matrix(qd[5:])
    inertia = sp.diag(Ix, Iy, Iz)
    T = (mP * v_p.dot(v_p) + mQ * v_q.dot(v_q) + (omega.T * inertia * omega)[0]) / 2
    U = g * (mP * xi_p[2] + mQ * xi_q[2])
    dT_dqd = sp.Matrix([sp.diff(T, v) for v in s.qd])
    M = dT_dqd.jacobian(qd)
    # d/dt(dT/dq') = M q'' + (d(dT/dq')/dq) q'; the rest of the equation is q''-free.
    h = dT_dqd.jacobian(q) * qd - sp.Matrix([sp.diff(T, v) for v in s.q])
    h += sp.Matrix([sp.diff(U, v) for v in s.q])
    return M.applyfunc(lambda e: sp.trigsimp(sp.expand(e))), h, T, U


def wrench_generalized_forces(s: Symbols) -> sp.Matrix:
    """Q of eq. (6) for a body wrench (F_b, tau_b) on the quad and a force on the payload."""
    xi_p, xi_q, _, R, W = kinematics(s)
    q = sp.Matrix(s.q)
    F_world = R * sp.Matrix(s.wrench[:3])
    Q = xi_q.jacobian(q).T * F_world
    Q += xi_p.jacobian(q).T * sp.Matrix(s.ext)
    Q[5:, 0] = Q[5:, 0] + W.T * sp.Matrix(s.wrench[3:])
    return Q


def paper_generalized_forces(
    s: Symbols, kF: sp.Symbol, kM: sp.Symbol, LQ: sp.Symbol, w: list[sp.Symbol]
) -> sp.Matrix:
    """The literal eq. (6) with the paper's forces (4) at the rotor hubs (5), forces fixed."""
    _, xi_q, _, R, _ = kinematics(s)
    q = sp.Matrix(s.q)
    e1, e2, e3 = R[:, 0], R[:, 1], R[:, 2]
    hubs = [xi_q + LQ * e1, xi_q + LQ * e2, xi_q - LQ * e1, xi_q - LQ * e2]
    horizontal = [
        kM * w[0] ** 2 * e2,
        kM * w[1] ** 2 * e1,
        -kM * w[2] ** 2 * e2,
        -kM * w[3] ** 2 * e1,
    ]
    forces = [kF * w[j] ** 2 * e3 + horizontal[j] for j in range(4)]
    Q = sp.zeros(8, 1)
    for F, xi in zip(forces, hubs, strict=True):
        Q += xi.jacobian(q).T * F
    return Q


def derive():
    """Everything the generated module needs: M blocks, f = Q - h, hover Jacobians."""
    s = make_symbols()
    M, h, T, U = lagrangian_terms(s)
    Q = wrench_generalized_forces(s)
    f = Q - h
    # The block structure (translation/cable vs. attitude) is a property of the model; check.
    assert all(sp.simplify(M[i, j]) == 0 for i in range(5) for j in range(5, 8))
    return s, M, f, T, U


def hover_substitutions(s: Symbols) -> dict:
    mP, mQ, _, g, _, _, _ = s.params
    subs = {v: 0 for v in s.q[:3] + s.q[5:] + s.qd + s.ext + s.wrench}
    subs[s.q[3]] = sp.pi / 2
    subs[s.q[4]] = 0
    subs[s.wrench[2]] = (mP + mQ) * g
    return subs


def hover_jacobians(s: Symbols, M: sp.Matrix, f: sp.Matrix):
    """Exact d(q'')/dx (8 x 16) and d(q'')/d(wrench) (8 x 6) at the hanging hover.

    At hover f = 0, so d(q'') = M0^-1 df; every entry is simplified, so structural zeros
    are exact zeros.
    """
    subs = hover_substitutions(s)
    x = []
    for qi, qdi in zip(s.q, s.qd, strict=True):
        x += [qi, qdi]
    M0_inv = sp.simplify(M.subs(subs).inv())
    assert all(sp.simplify(fi.subs(subs)) == 0 for fi in f), "hover is not an equilibrium"
    df_dx = f.jacobian(sp.Matrix(x)).subs(subs)
    df_dw = f.jacobian(sp.Matrix(s.wrench)).subs(subs)
    Jx = (M0_inv * df_dx).applyfunc(sp.simplify)
    Jw = (M0_inv * df_dw).applyfunc(sp.simplify)
    return Jx, Jw


def _printer():
    from sympy.printing.pycode import PythonCodePrinter

    class Printer(PythonCodePrinter):
        def _print_Pi(self, expr):
            return "math.pi"

    return Printer({"fully_qualified_modules": True, "standard": "python3"})


def generate_source() -> str:
    """The text of ``_dynamics_generated.py``."""
    s, M, f, T, U = derive()
    Jx, Jw = hover_jacobians(s, M, f)
    pr = _printer()

    # The state's names and order from the one layout (payload, cable, attitude lines).
    unpack = [
        f"    {', '.join(STATE_NAMES[i] for i in r)} = {', '.join(f'x[{i}]' for i in r)}"
        for r in (range(ALPHA), range(ALPHA, PHI), range(PHI, N_STATES))
    ]
    unpack.append("    mP, mQ, Lr, g, Ix, Iy, Iz = p[0], p[1], p[2], p[3], p[4], p[5], p[6]")

    outputs = []
    targets = []
    for i in range(5):
        for j in range(i, 5):
            outputs.append(M[i, j])
            targets.append(f"M11[{i}, {j}]")
    for i in range(3):
        for j in range(i, 3):
            outputs.append(M[5 + i, 5 + j])
            targets.append(f"M22[{i}, {j}]")
    for i in range(8):
        outputs.append(f[i])
        targets.append(f"fq[{i}]")
    repl, reduced = sp.cse(outputs, symbols=sp.numbered_symbols("t"), optimizations="basic")

    lines = [
        '"""Generated by ``python -m quadpayload.sim.plant.derivation`` '
        "from the paper's Lagrangian. "
        'Do not edit."""',
        "",
        "import math",
        "",
        "",
        "def mass_and_forces(x, wrench, ext, p, M11, M22, fq):",
        "    \"\"\"Fill M11 (5x5), M22 (3x3) and f (8) of M(q) q'' = f(q, q', wrench, ext).",
        "",
        "    x: state (paper order, 16); wrench: body force and moment (FLU, 6);",
        "    ext: external force on the payload (world, 3); p: mP, mQ, Lr, g, Ix, Iy, Iz.",
        '    """',
        *unpack,
        "    Fx, Fy, Fz = wrench[0], wrench[1], wrench[2]",
        "    tx, ty, tz = wrench[3], wrench[4], wrench[5]",
        "    Ex, Ey, Ez = ext[0], ext[1], ext[2]",
    ]
    for sym, expr in repl:
        lines.append(f"    {sym} = {pr.doprint(expr)}")
    for tgt, expr in zip(targets, reduced, strict=True):
        lines.append(f"    {tgt} = {pr.doprint(expr)}")
    for i in range(5):
        for j in range(i):
            lines.append(f"    M11[{i}, {j}] = M11[{j}, {i}]")
    for i in range(3):
        for j in range(i):
            lines.append(f"    M22[{i}, {j}] = M22[{j}, {i}]")
    lines += [
        "",
        "",
        "def energy(x, p):",
        '    """Kinetic plus potential energy T + U, J."""',
        *unpack,
    ]
    repl_e, red_e = sp.cse([T + U], symbols=sp.numbered_symbols("t"), optimizations="basic")
    for sym, expr in repl_e:
        lines.append(f"    {sym} = {pr.doprint(expr)}")
    lines.append(f"    return {pr.doprint(red_e[0])}")

    lines += [
        "",
        "",
        "def hover_jacobians(p, Jx, Jw):",
        "    \"\"\"Fill d(q'')/dx (8x16) and d(q'')/d(wrench) (8x6) at hover; zeros are left as",
        '    given (exact zeros of the symbolic derivation)."""',
        "    mP, mQ, Lr, g, Ix, Iy, Iz = p[0], p[1], p[2], p[3], p[4], p[5], p[6]",
    ]
    for name, J in (("Jx", Jx), ("Jw", Jw)):
        for i in range(J.rows):
            for j in range(J.cols):
                if J[i, j] != 0:
                    lines.append(f"    {name}[{i}, {j}] = {pr.doprint(J[i, j])}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    text = generate_source()
    GENERATED_PATH.write_text(text)
    print(f"wrote {GENERATED_PATH} ({len(text.splitlines())} lines)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
