"""Decoupled LMIs: the plant's 180-degree symmetry and its input-disjoint blocks.

Where the plant and the weights split into blocks that share no input, the LMIs are solved
per block (:func:`decoupled_split`); the airframe's 180-degree symmetry about body z splits
them into even and odd parts (:func:`split_for`). See docs/synthesis.md, "Structure".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from quadpayload.bridge.control.design import DesignConfig
from quadpayload.bridge.control.lmi_problem import Built, Scaled, get_problem, sym
from quadpayload.sim.plant.state import N_INPUTS, N_TRACKING, TRACKING_STATE_NAMES

# --------------------------------------------------------------------------------------
# Structure: the 180-degree symmetry of the airframe splits the LMIs in two

#: States that change sign when the airframe is turned by 180 degrees about body z
#: (horizontal motion, cable and tilt angles, horizontal integrals); the others (height,
#: yaw, height integral) do not.
ODD_STATES = (
    "xP",
    "dxP",
    "yP",
    "dyP",
    "alpha",
    "dalpha",
    "beta",
    "dbeta",
    "phi",
    "dphi",
    "theta",
    "dtheta",
    "ixP",
    "iyP",
)


@dataclass(frozen=True)
class Split:
    """Even/odd decomposition: states by index, inputs v = S du (S orthogonal)."""

    states: tuple[np.ndarray, ...]  # state indices per block ((even, odd) for the split)
    S: tuple[np.ndarray, ...]  # rows of the input rotation per block
    kind: str = "even/odd split"


def gram_factor(G: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """M with M' M = G (rows for the nonzero eigenvalues only)."""
    w, V = np.linalg.eigh(0.5 * (G + G.T))
    keep = w > tol * max(1.0, float(np.max(np.abs(w), initial=0.0)))
    return (np.sqrt(w[keep])[:, None] * V[:, keep].T) if keep.any() else np.zeros((0, G.shape[0]))


def split_for(s: Scaled, tol: float = 1e-9) -> Split | None:
    """The even/odd split if the scaled problem data have the 180-degree symmetry, else None.

    The symmetry maps the state by D = diag(+-1) and swaps opposite rotors. When A, B and
    every weight are invariant, averaging any feasible point with its image gives a feasible
    point with the same cost that is block diagonal in (even, odd) coordinates, so the
    restriction to block-diagonal X and R loses nothing, except that the ellipsoid must then
    also contain the mirrored initial error (the step turned by 180 degrees).
    """
    odd = np.array([TRACKING_STATE_NAMES.index(n) for n in ODD_STATES])
    even = np.setdiff1d(np.arange(N_TRACKING), odd)
    d = np.ones(N_TRACKING)
    d[odd] = -1.0
    scale = max(1.0, float(np.abs(s.B2).max()))
    pair = []
    for i in range(N_INPUTS):
        match = [
            j for j in range(N_INPUTS) if np.allclose(d * s.B2[:, i], s.B2[:, j], atol=tol * scale)
        ]
        if len(match) != 1:
            return None
        pair.append(match[0])
    if any(pair[pair[i]] != i for i in range(N_INPUTS)):
        return None
    rows_e, rows_o = [], []
    for i in range(N_INPUTS):
        j = pair[i]
        if j < i:
            continue
        e = np.zeros(N_INPUTS)
        e[i] += 1.0
        e[j] += 1.0
        rows_e.append(e / np.linalg.norm(e))
        if j != i:
            o = np.zeros(N_INPUTS)
            o[i], o[j] = 1.0, -1.0
            rows_o.append(o / np.sqrt(2.0))
    Se, So = np.array(rows_e), np.array(rows_o).reshape(-1, N_INPUTS)
    S = np.vstack([Se, So])

    def block_diag_ok(M: np.ndarray, ri, ci, rj, cj) -> bool:
        big = max(1.0, float(np.abs(M).max(initial=0.0)))
        return (
            np.abs(M[np.ix_(ri, cj)]).max(initial=0) <= tol * big
            and np.abs(M[np.ix_(rj, ci)]).max(initial=0) <= tol * big
        )

    if not block_diag_ok(s.A, even, even, odd, odd):
        return None
    B2r = s.B2 @ S.T
    ne = Se.shape[0]
    ie, io = np.arange(ne), np.arange(ne, N_INPUTS)
    if not block_diag_ok(B2r, even, ie, odd, io) or not block_diag_ok(
        s.B1 @ s.B1.T, even, even, odd, odd
    ):
        return None
    for G in (s.Q2, s.Ci.T @ s.Ci):
        if not block_diag_ok(G, even, even, odd, odd):
            return None
    for W in (S @ s.W2u @ S.T, S @ (s.Di.T @ s.Di) @ S.T):
        if not block_diag_ok(W, ie, ie, io, io):
            return None
    if np.abs(s.Ci.T @ s.Di).max(initial=0) > 0:  # cross terms: keep the full formulation
        return None
    return Split((even, odd), (Se, So))


def decoupled_split(s: Scaled, constrained: bool, tol: float = 1e-9) -> Split | None:
    """The exact decoupling of the scaled problem data into input-disjoint blocks, or None.

    States are grouped by the nonzero pattern of A, B1 B1', C2x' C2x and Ci' Ci (connected
    components); two groups whose input row spaces (rows of B2 restricted to them) are not
    orthogonal are merged. The orthonormal bases of those row spaces, stacked, are an input
    rotation v = S du in which A, B2, B1 B1' and every weight are block diagonal. For the
    paper's airframe this gives a horizontal block (14 states: x and y chains, coupled through
    the rotors' horizontal forces; inputs w1 - w3, w2 - w4), height (3; collective) and yaw
    (2; w1 - w2 + w3 - w4).

    Without constraints a block-diagonal X and R lose nothing (flip the sign of one block's
    states and inputs: every LMI and the cost are invariant; average). With constraints the
    input bounds |du_i| and the step's level couple the blocks, so the blocks the step excites
    stay in one block (their correlation in X is what lets the ellipsoid hold the step; see
    docs/synthesis.md) and only the blocks it does not excite are split off: there the
    restriction is not exact in general, measured 3e-5 relative in the H-infinity bound.
    Returns None when the data do not decouple (or nothing would be split).
    """
    n = N_TRACKING
    pattern = np.abs(s.A) + np.abs(s.A.T)
    for G in (s.B1 @ s.B1.T, s.Q2, s.Ci.T @ s.Ci):
        pattern = pattern + np.abs(G)
    big = max(1.0, float(pattern.max()))
    adj = pattern > tol * big
    label = -np.ones(n, dtype=int)
    groups: list[list[int]] = []
    for start in range(n):
        if label[start] >= 0:
            continue
        label[start] = len(groups)
        todo, members = [start], []
        while todo:
            i = todo.pop()
            members.append(i)
            for j in np.flatnonzero(adj[i]):
                if label[j] < 0:
                    label[j] = label[start]
                    todo.append(int(j))
        groups.append(sorted(members))
    scale = max(1.0, float(np.abs(s.B2).max()))

    def row_space(idx: list[int]) -> np.ndarray:
        Bk = s.B2[idx]
        if not Bk.size:
            return np.zeros((0, N_INPUTS))
        _, sv, Vt = np.linalg.svd(Bk, full_matrices=True)
        return Vt[: int(np.sum(sv > tol * scale))]

    merged = True
    while merged:  # merge groups that share input directions
        merged = False
        spaces = [row_space(g) for g in groups]
        for a in range(len(groups)):
            for b in range(a + 1, len(groups)):
                if (
                    spaces[a].size
                    and spaces[b].size
                    and np.abs(spaces[a] @ spaces[b].T).max() > tol
                ):
                    groups[a] = sorted(groups[a] + groups.pop(b))
                    merged = True
                    break
            if merged:
                break
    spaces = [row_space(g) for g in groups]
    if any(sp.shape[0] == 0 for sp in spaces) or sum(sp.shape[0] for sp in spaces) != N_INPUTS:
        return None  # a group without inputs, or input directions that move nothing
    S = np.vstack(spaces)
    for W in (S @ s.W2u @ S.T, S @ (s.Di.T @ s.Di) @ S.T):
        off = W.copy()
        k = 0
        for sp in spaces:
            off[k : k + sp.shape[0], k : k + sp.shape[0]] = 0.0
            k += sp.shape[0]
        if np.abs(off).max(initial=0.0) > tol * max(1.0, float(np.abs(W).max(initial=0.0))):
            return None
    if np.abs(s.Ci.T @ s.Di).max(initial=0) > 0:
        return None
    if constrained and s.e0.size:
        excited = [k for k, g in enumerate(groups) if np.any(s.e0[g] != 0)]
        if len(excited) > 1:
            keep = [k for k in range(len(groups)) if k not in excited]
            groups = [sorted(sum((groups[k] for k in excited), []))] + [groups[k] for k in keep]
            spaces = [np.vstack([spaces[k] for k in excited])] + [spaces[k] for k in keep]
    if len(groups) < 2:
        return None
    return Split(
        tuple(np.array(g) for g in groups), tuple(spaces), kind=f"{len(groups)} decoupled blocks"
    )


def build_split(
    design: str,
    with_decay: bool,
    dims: tuple[tuple[int, int, int, int], ...],
    zc_index: tuple[tuple[int, ...], ...],
    e0_blocks: tuple[bool, ...],
    with_e0: bool,
    constrained: bool,
    min_gamma: bool,
    margin: float,
    perm: tuple[int, ...],
    s_rows: tuple[tuple[tuple[float, ...], ...], ...],
) -> Built:
    """The same LMIs as :func:`build`, one set per block (even, odd) of the split.

    ``dims[b] = (n_b, m_b, nzi_b, unused)``; ``perm`` lists the full state index of each block
    state (even first); X and R of the full problem are returned as expressions.
    """
    import cvxpy as cp

    P: dict[str, Any] = {}
    V: dict[str, Any] = {}
    cons: list[Any] = []
    cost = 0
    need_u = design in ("h2", "mixed") or constrained
    if design in ("hinf", "mixed"):
        if min_gamma:
            mu = cp.Variable(name="mu", nonneg=True)
            V["mu"] = mu
        else:
            mu = cp.Parameter(name="mu", nonneg=True)
            P["mu"] = mu
    if constrained:
        P["umax2"] = cp.Parameter(N_INPUTS, name="umax2", nonneg=True)
    Xb, Rb, Ub, t_e0 = [], [], [], []
    for b, (n, m, nzi, _) in enumerate(dims):
        eye = np.eye
        A = P[f"A{b}"] = cp.Parameter((n, n), name=f"A{b}")
        B2 = P[f"B2{b}"] = cp.Parameter((n, m), name=f"B2{b}")
        BB = P[f"B1B1{b}"] = cp.Parameter((n, n), name=f"B1B1{b}", PSD=True)
        X = cp.Variable((n, n), symmetric=True, name=f"X{b}")
        R = cp.Variable((m, n), name=f"R{b}")
        Xb.append(X)
        Rb.append(R)
        AXR = A @ X + X @ A.T + B2 @ R + R.T @ B2.T + BB
        if need_u:
            U = cp.Variable((m, m), symmetric=True, name=f"U{b}")
            Ub.append(U)
            if constrained and with_e0 and e0_blocks[b]:
                # The step's level in the same cone as the inputs, as in build.
                e0 = P[f"e0{b}"] = cp.Parameter((n, 1), name=f"e0{b}")
                t = cp.Variable((1, 1), name=f"t{b}", nonneg=True)
                c = cp.Variable((m, 1), name=f"c{b}")
                t_e0.append(t)
                cons.append(
                    cp.bmat([[U, c, R], [c.T, t, e0.T], [R.T, e0, X]]) >> margin * eye(n + m + 1)
                )
            else:
                cons.append(cp.bmat([[U, R], [R.T, X]]) >> margin * eye(n + m))
        else:
            cons.append(X >> margin * eye(n))
        if design in ("h2", "mixed"):
            Q2 = P[f"Q2{b}"] = cp.Parameter((n, n), name=f"Q2{b}", PSD=True)
            W2 = P[f"W2u{b}"] = cp.Parameter((m, m), name=f"W2u{b}", PSD=True)
            cost = cost + cp.sum(cp.multiply(Q2, X)) + cp.sum(cp.multiply(W2, Ub[b]))
        if design == "h2":
            cons.append(AXR << -margin * eye(n))
        if with_decay:
            Ad = P[f"Ad{b}"] = cp.Parameter((n, n), name=f"Ad{b}")
            cons.append(Ad @ X + X @ Ad.T + B2 @ R + R.T @ B2.T << -margin * eye(n))
        if design in ("hinf", "mixed"):
            if nzi:
                Ci = P[f"Ci{b}"] = cp.Parameter((nzi, n), name=f"Ci{b}")
                Di = P[f"Di{b}"] = cp.Parameter((nzi, m), name=f"Di{b}")
                CXR = Ci @ X + Di @ R
                cons.append(
                    cp.bmat([[AXR, CXR.T], [CXR, -mu * eye(nzi)]]) << -margin * eye(n + nzi)
                )
            else:
                cons.append(AXR << -margin * eye(n))
        if constrained:
            if zc_index[b]:
                zm = P[f"zmax2{b}"] = cp.Parameter(len(zc_index[b]), name=f"zmax2{b}", nonneg=True)
                cons.append(cp.hstack([X[i, i] for i in zc_index[b]]) <= zm)
    if constrained:
        # |du_i|^2 over the ellipsoid = (S' blockdiag(U_b) S)_ii, linear in the U_b
        Sb = [np.array(rows) for rows in s_rows]
        diag = sum(cp.sum(cp.multiply(Sb[b], Ub[b] @ Sb[b]), axis=0) for b in range(len(dims)))
        cons.append(diag <= P["umax2"])
        if t_e0:
            P["alpha"] = cp.Parameter(name="alpha", nonneg=True)
            cons.append(sum(t[0, 0] for t in t_e0) <= P["alpha"])
    if design in ("h2", "mixed"):
        objective = cp.Minimize(cost)
    elif design == "hinf" and min_gamma:
        objective = cp.Minimize(mu)
    else:
        objective = cp.Minimize(0)
    problem = cp.Problem(objective, cons)
    if not problem.is_dpp():  # pragma: no cover - guards edits of the formulation
        raise RuntimeError("split synthesis problem is not DPP")
    # Full X and R (scaled coordinates) for the caller, as expressions.
    n_tot = sum(d[0] for d in dims)
    Pm = np.zeros((n_tot, N_TRACKING))
    Pm[np.arange(n_tot), list(perm)] = 1.0
    nb = len(dims)
    Xd = cp.bmat(
        [
            [Xb[i] if i == j else np.zeros((dims[i][0], dims[j][0])) for j in range(nb)]
            for i in range(nb)
        ]
    )
    Rd = cp.bmat(
        [
            [Rb[i] if i == j else np.zeros((dims[i][1], dims[j][0])) for j in range(nb)]
            for i in range(nb)
        ]
    )
    V["Xblocks"], V["Rblocks"] = Xb, Rb
    V["X"] = Pm.T @ Xd @ Pm
    V["Rrot"] = Rd @ Pm  # v = S du coordinates; R = S' Rrot
    return Built(problem, P, V)


def split_data(s: Scaled, sp: Split, decay: float) -> dict[str, np.ndarray]:
    """Parameter values of the split problem."""
    vals: dict[str, np.ndarray] = {}
    for b in range(len(sp.states)):
        idx = sp.states[b]
        Sb = sp.S[b]
        vals[f"A{b}"] = s.A[np.ix_(idx, idx)]
        vals[f"Ad{b}"] = vals[f"A{b}"] + decay * np.eye(idx.size)
        vals[f"B2{b}"] = s.B2[idx] @ Sb.T
        vals[f"B1B1{b}"] = sym((s.B1 @ s.B1.T)[np.ix_(idx, idx)])
        vals[f"Q2{b}"] = sym(s.Q2[np.ix_(idx, idx)])
        vals[f"W2u{b}"] = sym(Sb @ s.W2u @ Sb.T)
        # An output with the same Gram matrix gives the same norms (z only enters as z'z).
        Gx = (s.Ci.T @ s.Ci)[np.ix_(idx, idx)]
        Gu = Sb @ (s.Di.T @ s.Di) @ Sb.T
        Mx, Mu = gram_factor(Gx), gram_factor(Gu)
        vals[f"Ci{b}"] = np.vstack([Mx, np.zeros((Mu.shape[0], idx.size))])
        vals[f"Di{b}"] = np.vstack([np.zeros((Mx.shape[0], Sb.shape[0])), Mu])
        local = {int(j): k for k, j in enumerate(idx)}
        zc = [local[i] for i in s.zc_index if i in local]
        vals[f"zc{b}"] = np.array(zc, dtype=int)
        vals[f"zmax2{b}"] = np.array(
            [s.zmax[k] ** 2 for k, i in enumerate(s.zc_index) if i in local]
        )
        if s.e0.size:
            vals[f"e0{b}"] = s.e0[idx].reshape(-1, 1)
    return vals


def split_problem(
    design: str,
    s: Scaled,
    split: Split,
    cfg: DesignConfig,
    constrained: bool,
    use_min: bool,
    gamma: float | None,
    decay: float,
    reuse: bool,
) -> Built:
    vals = split_data(s, split, decay)
    dims = tuple(
        (split.states[b].size, split.S[b].shape[0], vals[f"Ci{b}"].shape[0], 0)
        for b in range(len(split.states))
    )
    with_e0 = constrained and s.e0.size > 0
    e0_blocks = tuple(
        bool(with_e0 and np.any(vals[f"e0{b}"] != 0)) for b in range(len(split.states))
    )
    zc = tuple(
        tuple(vals[f"zc{b}"].tolist()) if constrained else () for b in range(len(split.states))
    )
    perm = tuple(int(i) for i in np.concatenate(split.states))
    key = (
        "split",
        design,
        decay > 0,
        dims,
        zc,
        e0_blocks,
        with_e0,
        constrained,
        use_min,
        cfg.margin,
        perm,
        tuple(tuple(tuple(float(v) for v in row) for row in Sb) for Sb in split.S),
    )
    built = get_problem(key, reuse, build_split)
    alpha = cfg.constraints.alpha
    for name, param in built.params.items():
        if name == "umax2":
            param.value = np.full(N_INPUTS, s.umax**2 / alpha)
        elif name == "alpha":
            param.value = alpha
        elif name == "mu":
            param.value = gamma**2
        elif name.startswith("zmax2"):
            param.value = vals[name] / alpha
        else:
            param.value = vals[name]
    return built
