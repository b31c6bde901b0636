"""The closed loop on the estimate (:func:`quadpayload.bridge.analysis.closed_loop.simulate` with
:class:`quadpayload.bridge.analysis.sensed_loop.SensedState` as its observer) as one compiled
(numba) loop, for campaigns.

Same arithmetic, same calls, in the same order: the sensor models of
:mod:`quadpayload.sim.plant.sensing` (the estimate and IMU with their random-walk biases, the
cable encoder, the ESCs; their noise drawn up front from the same generators, which give the
same numbers), the message fields and the flight's conversions of
:mod:`quadpayload.bridge.flight.sensor_inputs`, the estimator's fusion horizon, ordering,
prediction and update (the kernels of :mod:`quadpayload.bridge.estimation.kernels`, its
:class:`~quadpayload.bridge.estimation.rotors.RotorSpeeds` model, initialization through
:func:`quadpayload.bridge.estimation.initial.initial_state` itself), the law's kernel and the
plant's RK4 kernel. What it saves is the Python around them: about nine tenths of a run.

It covers the estimator's common path only. A reading that would roll the filter back, a
prediction the model refuses, a queue beyond its capacity, a cable near slack, a plant or law
that refuses a state: it stops and reports, and the caller flies the run again on the Python
path, so the result is always the Python path's. The test
``tests/test_sensed_loop_kernel.py`` holds the two paths to the same trajectory.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadpayload.bridge.analysis import closed_loop_kernel as ck
from quadpayload.bridge.analysis import sensed_filter_kernel as fk
from quadpayload.bridge.analysis import sensed_models_kernel as mk
from quadpayload.bridge.estimation import kernels as ek
from quadpayload.bridge.estimation.config import IDLE_PREDICT_S, LATEST_KEPT, SAME_INSTANT_S
from quadpayload.sim.plant import kernels
from quadpayload.sim.plant.state import ALPHA, BETA, XP, YP, ZP

#: Status codes of :func:`run` (what ends it): the run ended, the envelope or the estimator
#: ended it, or (the rest) the Python path must fly it.
DONE, STOP_TILT, STOP_ERROR, STOP_ESTIMATOR = 0, 1, 2, 3
NEAR_SLACK, LAW_FAILED, PLANT_FAILED, ROLLBACK, FILTER_FAULT, CAPACITY = 4, 5, 6, 7, 8, 9

#: Readings waiting for the fusion horizon at most (beyond: the Python path flies the run).
PENDING_CAPACITY = 1024


@numba.njit(cache=True)
def run(
    K, x, omega, x_d, u_d, t, mixer, ext, p, dt_p, substeps, delay, lag_tau, omega_max,
    lo, hi, max_dt, cos_max_tilt, max_error2, tension_min,
    cable_m, gravity, realism, period_s, est_noise, imu_noise, cable_noise, esc_noise,
    e_mixer, e_params, e_q, n_states, hover, cfg, gates, stds, omega_cmd_max,
    augmented, Kw, Kxi, phi, phi_dt, has_rotors,
    out_x, out_cmd, out_applied, out_du, out_ebar, out_sat,
):  # fmt: skip
    """Fly the closed loop on the estimate; fill the out_* arrays row by row. Returns
    (status, rows filled).

    ``realism``, ``cfg``: :func:`realism_array`, :func:`config_array`; ``period_s`` the rate
    samplers' periods (S_*); ``*_noise`` the models' standard normals, a row per sample;
    ``e_mixer``, ``e_params``, ``e_q``, ``n_states``, ``hover``: the estimator's model (its
    mixer, parameters with the drag appended, process noise, size, initial speeds);
    ``gates[m]`` the chi-square gate of m degrees of freedom; ``stds[s]`` the readings' stds
    per sensor; ``omega_cmd_max`` the ESCs' full-scale command. ``augmented``: the law is an
    :class:`~quadpayload.bridge.control.augmented_law.AugmentedLaw` (``K`` its ebar part,
    ``Kw``, ``Kxi`` the rotor and delay gains, ``phi`` its observer's transition over
    ``phi_dt``, ``has_rotors`` whether the gain feeds back rotor speeds), else a
    ``TrackingLaw`` (those unused).
    """
    n = t.shape[0]
    # ---- the law and the plant (as closed_loop_kernel.run)
    integral = np.zeros(3)
    offset = np.zeros(4)
    ebar = np.empty(19)
    du = np.empty(4)
    u = np.empty(4)
    sent = np.empty((n, 4))
    first = np.empty(4)
    for i in range(4):
        first[i] = u_d[0, i]
    engaged = False
    t_last = 0.0
    aug = np.zeros((7, 4))  # the law's scratch state (closed_loop_kernel.law_update)
    # ---- the sensor models
    next_s = np.full(7, -math.inf)
    est_last = math.nan
    bias = np.zeros(12)  # position, attitude, gyro, accel
    # samples: time, position NED 3, velocity NED 3, euler 3, rates FRD 3, accel FRD 3
    samples = np.empty((n + 1, mk.SAMPLE_WIDTH))
    n_samples = 0
    est_head = 0
    current = -1  # the visible sample
    stream_last = np.full(5, -math.inf)  # per stream (mk.S_ATT..S_ESC_STREAM)
    cable_q = np.empty((n + 1, 3))  # time, count_x, count_y
    n_cable = 0
    cable_head = 0
    i_est = 0
    i_cable = 0
    i_esc = 0
    esc_t = math.nan  # the latest ESC reading: time and rpm
    esc_rpm = np.zeros(4)
    cpr = int(realism[mk.R_CABLE_CPR])
    steps = int(realism[mk.R_MOTOR_STEPS])
    # ---- the estimator
    xe = np.zeros(n_states)
    Pe = np.zeros((n_states, n_states))
    Ae = np.zeros((n_states, n_states))
    ef = np.array([-math.inf, -math.inf, -math.inf])  # t_s, A_t, omega_t
    omega_e = hover.copy()
    initialized = False
    init_t = 0.0
    released = False
    now_set = False
    now_e = 0.0
    seen = np.zeros(4, dtype=np.bool_)
    latency = np.zeros(4)
    last_fused = np.full(4, -math.inf)
    first_gated = np.full(4, math.nan)
    pend_t = np.empty(PENDING_CAPACITY)
    pend_s = np.empty(PENDING_CAPACITY, dtype=np.int64)
    pend_z = np.empty((PENDING_CAPACITY, 6))
    n_pend = 0
    lat_t = np.empty((4, LATEST_KEPT))  # before initialization: the newest readings per sensor
    lat_z = np.empty((4, LATEST_KEPT, 6))
    lat_n = np.zeros(4, dtype=np.int64)  # how many were added (the ring holds the last 64)
    rot_t = np.empty((2, n + 2))
    rot_v = np.empty((3, n + 2, 4))
    rot_n = np.zeros(2, dtype=np.int64)
    lag = cfg[fk.C_LAG]
    y = np.empty(6)
    nis = np.empty(1)
    xq = np.empty(16)
    reading_t = np.empty(8)
    reading_s = np.empty(8, dtype=np.int64)
    reading_z = np.empty((8, 6))
    for k in range(n):
        tk = t[k]
        for i in range(16):
            out_x[k, i] = x[i]
        # ================= SensedState.state: sample, fuse what became visible, estimate
        n_new = 0
        if mk.due(next_s, period_s, mk.S_EST, tk):
            status, qdd = kernels.checked_accelerations(x, omega, ext, mixer, p)
            if status != kernels.OK:
                return PLANT_FAILED, k
            dt_s = 0.0 if math.isnan(est_last) else max(0.0, tk - est_last)
            est_last = tk
            if i_est >= est_noise.shape[0]:
                return CAPACITY, k
            mk.estimate_sample(tk, x, qdd, cable_m, gravity, realism, bias, est_noise[i_est],
                               imu_noise[i_est], dt_s, samples[n_samples])  # fmt: skip
            i_est += 1
            n_samples += 1
        limit = tk - realism[mk.R_EST_LATENCY] + 1e-9
        while est_head < n_samples and samples[est_head, 0] <= limit:
            current = est_head
            est_head += 1
        for s_i in range(mk.S_ATT, mk.S_ESC_STREAM):  # fk.ATTITUDE, LOCAL_POSITION_NED, HIGHRES_IMU
            if not mk.due(next_s, period_s, s_i, tk) or current < 0:
                continue
            e = samples[current]
            if e[0] == stream_last[s_i]:
                continue
            stream_last[s_i] = e[0]
            if n_new == reading_t.shape[0]:
                return CAPACITY, k
            rz = reading_z[n_new]
            if s_i == mk.S_ATT:
                reading_s[n_new] = fk.ATTITUDE
                reading_t[n_new] = (int(e[0] * 1e3) & 0xFFFFFFFF) * 1e-3
                rz[0], rz[1], rz[2] = e[7], -e[8], -e[9]
                rz[3], rz[4], rz[5] = e[10], -e[11], -e[12]
            elif s_i == mk.S_LPN:
                reading_s[n_new] = fk.POSITION
                reading_t[n_new] = (int(e[0] * 1e3) & 0xFFFFFFFF) * 1e-3
                rz[0], rz[1], rz[2] = e[1], -e[2], -e[3]
                rz[3], rz[4], rz[5] = e[4], -e[5], -e[6]
            else:
                reading_s[n_new] = fk.IMU
                reading_t[n_new] = int(mk.py_round(e[0] * 1e6)) * 1e-6
                rz[0], rz[1], rz[2] = e[13], -e[14], -e[15]
            n_new += 1
        if mk.due(next_s, period_s, mk.S_CABLE, tk):
            use = realism[mk.R_CABLE_NOISE] > 0
            if use and i_cable >= cable_noise.shape[0]:
                return CAPACITY, k
            cq = cable_q[n_cable]
            cq[0] = tk
            nx = cable_noise[i_cable, 0] if use else 0.0
            ny = cable_noise[i_cable, 1] if use else 0.0
            if not mk.cable_counts(x, realism, nx, ny, cpr, cq):
                return PLANT_FAILED, k
            if use:
                i_cable += 1
            n_cable += 1
        climit = tk - realism[mk.R_CABLE_LATENCY] + 1e-9
        while cable_head < n_cable and cable_q[cable_head, 0] <= climit:
            cq = cable_q[cable_head]
            cable_head += 1
            if n_new == reading_t.shape[0]:
                return CAPACITY, k
            reading_s[n_new] = fk.CABLE
            reading_t[n_new] = int(mk.py_round(cq[0] * 1e6)) * 1e-6
            reading_z[n_new, 0] = cq[1] * 2.0 * math.pi / cpr
            reading_z[n_new, 1] = cq[2] * 2.0 * math.pi / cpr
            n_new += 1
        # ---- PayloadEstimator.add for each, in the order they were made
        for r_i in range(n_new):
            s = reading_s[r_i]
            rt = reading_t[r_i]
            mz = fk.SIZES[s]
            seen[s] = True
            zz = reading_z[r_i, :mz].copy()
            sd = stds[s, :mz].copy()
            if fk.check(s, zz, sd) != 0 or not math.isfinite(rt):
                continue  # refused and counted
            if now_set:
                if rt > now_e + cfg[fk.C_FUTURE_TOL]:
                    continue
                lag_r = max(0.0, now_e - rt)
                latency[s] = max(lag_r, 0.98 * latency[s])
            if not initialized:
                slot = lat_n[s] % LATEST_KEPT
                lat_t[s, slot] = rt
                for i in range(mz):
                    lat_z[s, slot, i] = zz[i]
                lat_n[s] += 1
            elif rt < ef[0]:
                return ROLLBACK, k
            if n_pend == PENDING_CAPACITY:
                return CAPACITY, k
            at = n_pend  # after every reading at or before rt: (t, seq) order
            while at > 0 and pend_t[at - 1] > rt:
                at -= 1
            for j in range(n_pend, at, -1):
                pend_t[j] = pend_t[j - 1]
                pend_s[j] = pend_s[j - 1]
                for i in range(6):
                    pend_z[j, i] = pend_z[j - 1, i]
            pend_t[at] = rt
            pend_s[at] = s
            for i in range(mz):
                pend_z[at, i] = zz[i]
            n_pend += 1
        # ---- the ESCs (sampled before the stream sends the latest)
        if mk.due(next_s, period_s, mk.S_ESC, tk):
            for i in range(4):
                v = omega[i] * mk.RAD_S_TO_RPM
                if realism[mk.R_ESC_NOISE] > 0:
                    if i_esc >= esc_noise.shape[0]:
                        return CAPACITY, k
                    v = v + realism[mk.R_ESC_NOISE] * esc_noise[i_esc, i]
                esc_rpm[i] = int(mk.py_round(max(0.0, v)))
            if realism[mk.R_ESC_NOISE] > 0:
                i_esc += 1
            esc_t = tk
        if mk.due(next_s, period_s, mk.S_ESC_STREAM, tk) and not math.isnan(esc_t):
            if esc_t != stream_last[mk.S_ESC_STREAM]:
                stream_last[mk.S_ESC_STREAM] = esc_t
                w_esc = esc_rpm / mk.RAD_S_TO_RPM
                t_esc = int(mk.py_round(esc_t * 1e6)) * 1e-6
                if not fk.measured(t_esc, w_esc, rot_t, rot_v, rot_n, hover, lag,
                                 cfg[fk.C_ESC_WEIGHT]):  # fmt: skip
                    return CAPACITY, k
        # ---- PayloadEstimator.advance
        now_e = tk
        now_set = True
        advanced = initialized
        if not initialized:
            started, t0, n_pend = fk.initialize(lat_t, lat_z, lat_n, stds, cfg, e_params,
                                                n_states, xe, Pe, ef, seen, last_fused,
                                                pend_t, pend_s, pend_z, n_pend)  # fmt: skip
            if started:
                released = False
                initialized = True
                init_t = t0
                advanced = True
        if advanced:
            worst = 0.0
            for s in range(4):
                if seen[s]:
                    worst = max(worst, latency[s])
            horizon = now_e - min(cfg[fk.C_MAX_FUSION_DELAY], worst + 1e-4)
            if not released and ef[0] - init_t >= cfg[fk.C_CONVERGE_MIN]:
                released = True
                fk.release_parameters(xe, Pe, cfg[fk.C_VAR_LENGTH], cfg[fk.C_VAR_MASS])
            head = 0
            while head < n_pend and pend_t[head] <= horizon:
                rt = pend_t[head]
                s = pend_s[head]
                head += 1
                if not fk.predict_to(rt, ef, xe, Pe, Ae, omega_e, e_mixer, e_params, e_q, cfg,
                                   rot_t, rot_v, rot_n, hover):  # fmt: skip
                    return FILTER_FAULT, k
                mz = fk.SIZES[s]
                if s != fk.IMU or abs(rt - ef[2]) <= SAME_INSTANT_S:
                    om = omega_e
                else:
                    om = np.empty(4)
                    fk.speed(rt, -1, rot_t, rot_v, rot_n, hover, lag, om)
                zz = pend_z[head - 1, :mz].copy()
                sd = stds[s, :mz].copy()
                yy = y[:mz]
                status = fk.update(s, zz, sd, xe, Pe, om, e_mixer, e_params, gates[mz], yy, nis)
                if status == ek.FUSED:
                    last_fused[s] = max(last_fused[s], rt)
                    first_gated[s] = math.nan
                elif status == ek.GATED and math.isnan(first_gated[s]):
                    first_gated[s] = rt
            if head:
                for j in range(head, n_pend):
                    pend_t[j - head] = pend_t[j]
                    pend_s[j - head] = pend_s[j]
                    for i in range(6):
                        pend_z[j - head, i] = pend_z[j, i]
                n_pend -= head
            if horizon - ef[0] > IDLE_PREDICT_S:
                if not fk.predict_to(horizon, ef, xe, Pe, Ae, omega_e, e_mixer, e_params, e_q,
                                   cfg, rot_t, rot_v, rot_n, hover):  # fmt: skip
                    return FILTER_FAULT, k
        # ---- the law: on the estimate at the instant the command applies, else hold
        if initialized:
            t_est = tk + cfg[fk.C_COMMAND_DELAY]
            for i in range(16):
                xq[i] = xe[i]
            span = t_est - ef[0]
            if span > SAME_INSTANT_S:
                ns = max(1, math.ceil(span / (2.0 * cfg[fk.C_MAX_STEP]) - 1e-9))
                h = span / ns
                omegas = np.empty((ns, 4))
                wq = np.empty(4)
                for i in range(ns):
                    fk.speed(ef[0] + (i + 0.5) * h, -1, rot_t, rot_v, rot_n, hover, lag, wq)
                    for c in range(4):
                        omegas[i, c] = wq[c]
                dts = np.empty(ns)
                dts.fill(h)
                xs = xe.copy()
                if ek.propagate_state(xs, omegas, dts, e_mixer, e_params) == 0:
                    for i in range(16):
                        xq[i] = xs[i]
            dt = 0.0 if not engaged else min(tk - t_last, max_dt)
            if not engaged:
                for i in range(3):
                    integral[i] = 0.0
            if not ck.law_update(K, xq, x_d[k], u_d[k], offset, integral, dt, lo, hi,
                                 not engaged, augmented, Kw, Kxi, phi, phi_dt, has_rotors, aug,
                                 ebar, du, u, out_ebar[k], out_du[k], out_sat[k],
                                 out_cmd[k]):  # fmt: skip
                return LAW_FAILED, k
            engaged = True
            t_last = tk
        else:
            for i in range(19):
                out_ebar[k, i] = 0.0
            for i in range(4):
                out_du[k, i] = 0.0
                out_sat[k, i] = False
                out_cmd[k, i] = u_d[0, i]
        # ---- to the rotors: clip, the estimator's rotor model, the ESCs' quantization
        uc = np.empty(4)
        for i in range(4):
            uc[i] = min(max(out_cmd[k, i], 0.0), omega_max)
        if not fk.command(tk + cfg[fk.C_COMMAND_DELAY], uc, rot_t, rot_v, rot_n, hover, lag):
            return CAPACITY, k
        for i in range(4):
            if steps > 0:
                kq = steps / omega_cmd_max
                back = omega_cmd_max * 1.0 / steps
                sent[k, i] = mk.py_round(uc[i] * kq) * back
            else:
                sent[k, i] = uc[i]
            out_applied[k, i] = sent[k, i]
        if k == n - 1:
            break
        outside = ck.outside_envelope(x, x_d[k], cos_max_tilt, max_error2)
        if outside:
            return (STOP_TILT if outside == ck.ENVELOPE_TILT else STOP_ERROR), k + 1
        if k % 10 == 0 and initialized:
            # PayloadEstimator.health
            for s in (fk.POSITION, fk.ATTITUDE, fk.CABLE):
                if now_e - last_fused[s] > cfg[fk.C_MAX_SENSOR_AGE]:
                    return STOP_ESTIMATOR, k + 1
            if not fk.max_std(Pe, XP, YP, ZP, 3) <= cfg[fk.C_MAX_POS_STD]:
                return STOP_ESTIMATOR, k + 1
            if not fk.max_std(Pe, ALPHA, BETA, BETA, 2) <= cfg[fk.C_MAX_ANGLE_STD]:
                return STOP_ESTIMATOR, k + 1
        status = ck.plant_period(k, x, omega, sent, first, substeps, delay, mixer, ext, p, dt_p,
                                 lag_tau, omega_max, tension_min)  # fmt: skip
        if status:
            return (PLANT_FAILED if status == ck.PERIOD_PLANT_FAILED else NEAR_SLACK), k + 1
    return DONE, n
