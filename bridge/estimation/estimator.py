"""The payload-state estimator: an EKF on the paper's 8-DOF model, with time done right.

Readings (:class:`Reading`) carry their sample time on the filter's clock. They wait in a
queue until the *fusion horizon*, which trails "now" by the largest latency seen recently (at
most ``max_fusion_delay_s``), and are fused in time order: predict to the reading's instant
with the rotor speeds of that instant (:class:`~.rotors.RotorSpeeds`), then update. A reading
that arrives behind the horizon anyway rolls the filter back to the last snapshot before it
and re-fuses what came after (the short history); one older than ``history_s`` is refused as
late. The law gets :meth:`PayloadEstimator.estimate` at the instant its command applies: the
fused state propagated over the delay with the rotor speeds known for it. This is the
delayed-horizon scheme of PX4's EKF2 (fusion horizon plus output predictor) on our model.

Bad data never reaches the state: non-finite, malformed or out-of-range readings are refused
and counted; readings whose innovation fails the chi-square gate are dropped and counted;
readings stamped in the future and jumps of "now" are clock steps. A silent or rejected
sensor lets the covariance grow; :meth:`PayloadEstimator.health` names the first bound
crossed (sensor age, standard deviation, clock step), which the flight turns into a hand-back
with reason "estimator".

Pure: no I/O, no clock of its own; the caller says what time it is.
"""

from __future__ import annotations

import bisect
import heapq
import itertools
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from quadpayload.bridge.estimation import kernels as k
from quadpayload.bridge.estimation.config import (
    IDLE_PREDICT_S,
    LATEST_KEPT,
    SAME_INSTANT_S,
    EstimatorConfig,
)
from quadpayload.bridge.estimation.initial import initial_state
from quadpayload.bridge.estimation.readings import (
    ACCEL,
    ATTITUDE,
    BODY_RATES,
    CABLE,
    LIMITS,
    QUAD_POS,
    QUAD_VEL,
    Counters,
    Estimate,
    EstimatorError,
    Reading,
    SensorStats,
)
from quadpayload.bridge.estimation.rotors import RotorSpeeds
from quadpayload.bridge.estimation.uncertainty import max_std, std_given
from quadpayload.sim.plant.state import (
    ALPHA,
    BETA,
    CABLE_ANGLES,
    N_STATES,
    PAYLOAD_POSITION,
)

_PAYLOAD_POS = list(PAYLOAD_POSITION)
_CABLE_ANGLES = list(CABLE_ANGLES)


_OUTCOMES = {k.FUSED: "fused", k.GATED: "gated"}
#: Flight is refused while a required sensor's mean NIS per degree of freedom exceeds this
#: (consistent noise gives 1): readings the filter keeps disagreeing with mean a noise model
#: that does not fit, and an estimate that only its own covariance calls converged.
_MAX_NIS_RATIO = 4.0


@dataclass
class _Snapshot:
    t_s: float
    x: np.ndarray
    P: np.ndarray


@dataclass
class _Fused:
    t_s: float
    seq: int
    reading: Reading
    outcome: str = ""


class PayloadEstimator:
    """EKF of the 16-state paper vector from quad pose, rates, cable angles, IMU, rotors.

    Parameters
    ----------
    plant
        :class:`sim.plant` Plant (its ``mixer`` and ``params`` arrays drive the kernels).
    hover_rad_s
        Rotor speeds assumed before any command or ESC reading (model order, rad/s).
    config
        Noise, gates, timing, bounds.
    required
        Sensors needed to initialize and to fly (a sensor in it that goes silent or is
        rejected for ``max_sensor_age_s`` makes :meth:`health` fail).
    """

    def __init__(
        self,
        plant: object,
        hover_rad_s: np.ndarray,
        config: EstimatorConfig | None = None,
        required: Iterable[str] = ("position", "attitude", "cable"),
    ) -> None:
        config = config or EstimatorConfig()
        self.config = config
        self.required = tuple(required)
        self._mixer = np.ascontiguousarray(plant.mixer, dtype=float)
        base = np.asarray(plant.params, dtype=float)
        # The quad's linear drag coefficient after the plant's own parameters (kernels):
        # EKF2's momentum drag on the airframe's whole mass.
        drag = config.momentum_drag_1_s * float(base[0] + base[1])
        self._params = np.ascontiguousarray(np.append(base, drag))
        self.cable_length_m = float(self._params[2])
        self.payload_mass_kg = float(self._params[0])
        pn = config.process_noise
        self._q = np.array([pn.payload_m2_s3] * 3 + [pn.cable_rad2_s3] * 2
                           + [pn.attitude_rad2_s3] * 3 + [pn.cable_offset_rad2_s]
                           + [pn.position_bias_m2_s] + [pn.cable_length_m2_s]
                           + [pn.payload_mass_kg2_s] + [pn.wind_force_n2_s]
                           + [pn.air_velocity_m2_s3])  # fmt: skip
        #: The filter's size: with the wind's force on the payload where it is estimated,
        #: and then the air's velocity the quad's drag acts against.
        self.n_states = (k.NF_AIR if config.air_velocity_std_m_s > 0
                         else k.NF_WIND if config.wind_force_std_n > 0 else k.NF)  # fmt: skip
        self._param_std = np.array([
            0.15 * self.cable_length_m if config.cable_length_std_m is None
            else config.cable_length_std_m,
            0.25 * self.payload_mass_kg if config.payload_mass_std_kg is None
            else config.payload_mass_std_kg,
        ])  # fmt: skip
        # A parameter taken as known gets no random walk either.
        for i, std in zip((10, 11), self._param_std, strict=True):
            if std == 0.0:
                self._q[i] = 0.0
        self.rotors = RotorSpeeds(hover_rad_s, config.motor_lag_s, 2 * config.history_s,
                                  config.esc_weight)  # fmt: skip
        self.counters = Counters()
        self.sensors: dict[str, SensorStats] = {}
        self._gates: dict[int, float] = {}
        self._seq = itertools.count()
        self._pending: list[tuple[float, int, _Fused]] = []
        self._fused: deque[_Fused] = deque()
        self._snapshots: deque[_Snapshot] = deque()
        self._latest: dict[str, deque[Reading]] = {}
        # The filter's state: the plant's, then the encoder's offsets (kernels.NF).
        self.x = np.zeros(self.n_states)
        self.P = np.zeros((self.n_states, self.n_states))
        self._A = np.zeros((self.n_states, self.n_states))
        self._A_t = -math.inf
        self._omega_t = -math.inf
        self._omega = np.asarray(hover_rad_s, dtype=float)
        self.t_s = -math.inf
        self.now_s: float | None = None
        self.initialized_s: float | None = None
        self.clock_fault: str | None = None
        self.fault: str | None = None
        self.last_step_nis: dict[str, float] = {}
        self._parameters_released = False

    def model_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the kernels' inputs: mixer, parameters + drag, process noise, param stds."""
        return self._mixer.copy(), self._params.copy(), self._q.copy(), self._param_std.copy()

    # ---------------------------------------------------------------- inputs
    def command(self, t_apply_s: float, omega_rad_s: np.ndarray) -> None:
        """The rotor speeds commanded from ``t_apply_s`` on (model order, rad/s)."""
        self.rotors.command(t_apply_s, omega_rad_s)

    def rotor_speeds_measured(self, t_s: float, omega_rad_s: np.ndarray) -> bool:
        """ESC-measured rotor speeds sampled at ``t_s``; refused (False) if not finite/in range."""
        omega = np.asarray(omega_rad_s, dtype=float)
        if omega.shape != (4,) or not np.all(np.isfinite(omega)) or not math.isfinite(t_s):
            self.counters.nonfinite += 1
            return False
        if np.any(omega < 0.0) or np.any(omega > 1e4):
            self.counters.out_of_range += 1
            return False
        return self.rotors.measured(t_s, omega)

    def add(self, reading: Reading) -> str:
        """Take one reading; returns ``queued`` or why it was refused (and counts it)."""
        c = self.counters
        c.received += 1
        st = self.sensors.get(reading.sensor)
        if st is None:
            st = self.sensors[reading.sensor] = SensorStats(kinds=reading.kinds)
        st.received += 1
        z, std = reading.z, reading.std
        if not reading.valid:
            c.invalid += 1
            st.refused += 1
            return "invalid"
        check = k.check_reading(reading.kinds, z, std, LIMITS)
        if check == 1 or not math.isfinite(reading.t_s):
            c.nonfinite += 1
            st.refused += 1
            return "nonfinite"
        if check == 2:
            c.out_of_range += 1
            st.refused += 1
            return "out of range"
        now = self.now_s
        if now is not None:
            if reading.t_s > now + self.config.future_tolerance_s:
                c.future += 1
                st.refused += 1
                return "future"
            lag = max(0.0, now - reading.t_s)
            st.latency_s = max(lag, 0.98 * st.latency_s)
        if self.initialized_s is None:
            self._latest.setdefault(reading.sensor, deque(maxlen=LATEST_KEPT)).append(reading)
            self._push(reading)
            return "queued"
        if reading.t_s < self.t_s:
            if not self._roll_back_for(reading.t_s):
                c.late += 1
                st.late += 1
                return "late"
        self._push(reading)
        return "queued"

    def _push(self, reading: Reading) -> None:
        seq = next(self._seq)
        heapq.heappush(self._pending, (reading.t_s, seq, _Fused(reading.t_s, seq, reading)))

    # ---------------------------------------------------------------- time
    @property
    def fusion_delay_s(self) -> float:
        """How far the fusion horizon trails "now": the largest recent latency, bounded."""
        lat = max((s.latency_s for s in self.sensors.values()), default=0.0)
        return min(self.config.max_fusion_delay_s, lat + 1e-4)

    def advance(self, now_s: float) -> None:
        """Move "now" to ``now_s`` and fuse every reading up to the fusion horizon."""
        if not math.isfinite(now_s):
            self.counters.nonfinite += 1
            return
        if self.now_s is not None:
            jump = now_s - self.now_s
            if jump > self.config.max_clock_jump_s or jump < -self.config.future_tolerance_s:
                self.counters.clock_steps += 1
                if self.clock_fault is None:
                    self.clock_fault = (f"clock step of {jump:+.3f} s (limit "
                                        f"{self.config.max_clock_jump_s:g} s)")  # fmt: skip
                return
            if jump < 0:
                return
        self.now_s = now_s
        if self.initialized_s is None and not self._try_initialize():
            return
        horizon = now_s - self.fusion_delay_s
        self.last_step_nis = {}
        if not self._parameters_released and self.t_s - self.initialized_s >= (
            self.config.converge_min_s
        ):
            self._release_parameters()
        while self._pending and self._pending[0][0] <= horizon:
            t, _, item = heapq.heappop(self._pending)
            self._predict_to(t)
            self._fuse(item)
        if horizon - self.t_s > IDLE_PREDICT_S:
            self._predict_to(horizon)
            self._snapshot()
        self._prune()

    def _predict_to(self, t_s: float) -> None:
        cfg = self.config
        while t_s - self.t_s > SAME_INSTANT_S:
            dt = min(cfg.max_step_s, t_s - self.t_s)
            self._omega_t = self.t_s + 0.5 * dt
            omega = self._omega = self.rotors.speed(self._omega_t)
            relin = self.t_s - self._A_t >= cfg.relinearize_s - 1e-9
            status = k.predict(self.x, self.P, self._A, omega, self._mixer, self._params,
                               self._q, dt, relin)  # fmt: skip
            if status != 0:
                self.counters.singular += 1
                self.fault = "the model became singular or non-finite in the prediction"
                return
            if relin:
                self._A_t = self.t_s
            self.t_s += dt

    def _gate(self, m: int) -> float:
        if m not in self._gates:
            self._gates[m] = float(chi2.ppf(self.config.gate_probability, m))
        return self._gates[m]

    def _fuse(self, item: _Fused) -> None:
        r = item.reading
        st = self.sensors[r.sensor]
        m = r.z.shape[0]
        y = np.empty(m)
        nis = np.empty(1)
        if ACCEL not in r.kinds or abs(item.t_s - self._omega_t) <= SAME_INSTANT_S:
            omega = self._omega  # only the specific force depends on the rotor speeds
        else:
            omega = self.rotors.speed(item.t_s)
        status = k.update(r.kinds, r.z, r.std, self.x, self.P, omega, self._mixer,
                          self._params, self._gate(m), y, nis)  # fmt: skip
        outcome = _OUTCOMES.get(status, "singular")
        self._count(item, outcome)
        st.last_innovation = y
        st.last_nis = nis_value = float(nis[0])
        ratio = min(nis_value / m, 100.0)  # bounded: one outlier must not dominate
        st.nis_ratio = ratio if math.isnan(st.nis_ratio) else 0.98 * st.nis_ratio + 0.02 * ratio
        self.last_step_nis[r.sensor] = nis_value
        if outcome == "fused":
            st.last_fused_s = max(st.last_fused_s, item.t_s)
            st.first_gated_s = None
            # A snapshot at most every prediction step (a rollback re-fuses what followed).
            if self.t_s - self._snapshots[-1].t_s >= self.config.max_step_s - 1e-9:
                self._snapshot()
        elif outcome == "gated" and st.first_gated_s is None:
            st.first_gated_s = item.t_s
        self._fused.append(item)

    def _snapshot(self) -> None:
        self._snapshots.append(_Snapshot(self.t_s, self.x.copy(), self.P.copy()))

    def _count(self, item: _Fused, outcome: str) -> None:
        """Count a fusion's outcome once per reading (a re-fusion after a rollback replaces
        the reading's earlier outcome instead of adding to it)."""
        c, st = self.counters, self.sensors[item.reading.sensor]
        if item.outcome == outcome:
            return
        if not item.outcome and outcome == "fused":  # the usual case, first and short
            c.fused += 1
            st.fused += 1
            item.outcome = outcome
            return
        for name, delta in ((item.outcome, -1), (outcome, +1)):
            if name == "fused":
                c.fused += delta
                st.fused += delta
            elif name == "gated":
                c.gated += delta
                st.gated += delta
            elif name == "singular":
                c.singular += delta
        item.outcome = outcome

    def _roll_back_for(self, t_s: float) -> bool:
        """Restore the newest snapshot at or before ``t_s`` and re-queue what was fused after
        it; False if the history does not reach back that far."""
        snaps = self._snapshots
        if not snaps or snaps[0].t_s > t_s:
            return False
        times = [s.t_s for s in snaps]
        i = bisect.bisect_right(times, t_s) - 1
        snap = snaps[i]
        while len(snaps) > i + 1:
            snaps.pop()
        self.x = snap.x.copy()
        self.P = snap.P.copy()
        self.t_s = snap.t_s
        self._A_t = -math.inf
        # Readings at the snapshot's own instant are in it already (snapshots follow fusions).
        while self._fused and self._fused[-1].t_s > snap.t_s:
            item = self._fused.pop()
            heapq.heappush(self._pending, (item.t_s, item.seq, item))
        self.counters.rollbacks += 1
        return True

    def _prune(self) -> None:
        cut = self.t_s - self.config.history_s
        while self._snapshots and self._snapshots[0].t_s < cut and len(self._snapshots) > 1:
            self._snapshots.popleft()
        while self._fused and self._fused[0].t_s < cut:
            self._fused.popleft()

    # ---------------------------------------------------------------- initialization
    def _try_initialize(self) -> bool:
        """Start from the newest reading of every required sensor, once they are consistent
        (finite, sampled within ``init_window_s`` of each other)."""
        latest = self._latest
        if any(name not in latest for name in self.required):
            return False
        # Around the newest reading of the most delayed required sensor, the reading of every
        # sensor nearest in time (sensors have different latencies).
        t_ref = min(latest[name][-1].t_s for name in self.required)
        chosen = [min(rs, key=lambda r: abs(r.t_s - t_ref)) for rs in latest.values()]
        chosen = [r for r in chosen if abs(r.t_s - t_ref) <= self.config.init_window_s]
        by_kind: dict[int, tuple[Reading, np.ndarray]] = {}
        for r in chosen:
            at = 0
            for kind in r.kinds:
                size = k.KIND_SIZES[kind]
                if kind not in by_kind:
                    by_kind[kind] = (r, r.z[at : at + size])
                at += size
        kinds_needed = {QUAD_POS, QUAD_VEL, ATTITUDE, BODY_RATES}
        if not kinds_needed <= set(by_kind):
            return False
        if {r.sensor for r in chosen} < set(self.required):
            return False
        used = [by_kind[kd][0] for kd in by_kind if kd in kinds_needed | {CABLE}]
        t0 = max(r.t_s for r in used)
        x16, P16 = initial_state(
            by_kind[QUAD_POS][1], by_kind[QUAD_VEL][1], by_kind[ATTITUDE][1],
            by_kind[BODY_RATES][1], by_kind[CABLE][1] if CABLE in by_kind else None,
            self.cable_length_m, float(np.max(by_kind[QUAD_POS][0].std_of(QUAD_POS))),
            float(np.max(by_kind[QUAD_VEL][0].std_of(QUAD_VEL))),
        )  # fmt: skip
        x = np.zeros(self.n_states)
        x[:N_STATES] = x16
        P = np.zeros((self.n_states, self.n_states))
        P[:N_STATES, :N_STATES] = P16
        P[k.OFFSET_X, k.OFFSET_X] = P[k.OFFSET_Y, k.OFFSET_Y] = (
            self.config.cable_offset_std_rad**2)  # fmt: skip
        for i in (k.BIAS_X, k.BIAS_Y, k.BIAS_Z):
            P[i, i] = self.config.position_bias_std_m**2
        # The parameters at the airframe's values; the payload hangs L along the cable from
        # the quad, so its position's prior carries the length's: d p_P / d L = -r.
        x[k.CABLE_LENGTH], x[k.PAYLOAD_MASS] = self.cable_length_m, self.payload_mass_kg
        for i in range(k.NF, min(self.n_states, k.NF_WIND)):  # the wind's force, where estimated
            P[i, i] = self.config.wind_force_std_n**2
        for i in range(k.NF_WIND, self.n_states):  # the air's velocity, where estimated
            P[i, i] = self.config.air_velocity_std_m_s**2
        self.x, self.P, self.t_s = x, P, t0
        self._parameters_released = False
        self.initialized_s = t0
        for st in self.sensors.values():
            st.last_fused_s = t0
        # Readings up to t0 went into the initial state (or are older than it).
        self._pending = [e for e in self._pending if e[0] > t0]
        heapq.heapify(self._pending)
        self._latest.clear()
        self._snapshots.append(_Snapshot(t0, x.copy(), P.copy()))
        return True

    def _release_parameters(self) -> None:
        """Give the cable length and payload mass their prior uncertainty, once the plant
        states have settled (``converge_min_s`` after the start). From the start, the
        first updates (cable rates and velocities still uncertain by tenths) would move the
        parameters on the products of those uncertainties (the quad's velocity is
        v_P + L rho'), which are not information about them. The payload then hangs L along
        the cable from the quad, so its position takes the length's uncertainty with it:
        d p_P / d L = -r, r the cable's unit vector from payload to quad."""
        self._parameters_released = True
        var_l, var_m = self._param_std**2
        x, P = self.x, self.P
        P[k.PAYLOAD_MASS, k.PAYLOAD_MASS] += var_m
        a, b = x[ALPHA], x[BETA]
        r = np.array([-math.sin(b), -math.cos(a) * math.cos(b), math.sin(a) * math.cos(b)])
        # p_P = p_Q - L r: the new uncertainty of L, carried into p_P and its covariances.
        J = np.zeros(self.n_states)
        J[_PAYLOAD_POS] = -r
        J[k.CABLE_LENGTH] = 1.0
        P += var_l * np.outer(J, J)

    # ---------------------------------------------------------------- outputs
    @property
    def cable_offsets_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """The encoder's mounting offsets (angle_x, angle_y) as estimated, and their stds."""
        i = [k.OFFSET_X, k.OFFSET_Y]
        return self.x[i].copy(), np.sqrt(np.diag(self.P)[i])

    def parameters(self) -> dict[str, float]:
        """The cable length (m) and payload mass (kg) as estimated, with their stds (and the
        wind's force on the payload, N, and the air's horizontal velocity, m/s, world NWU, where
        they are estimated)."""
        d = np.sqrt(np.clip(np.diag(self.P), 0.0, None))
        i, j = k.CABLE_LENGTH, k.PAYLOAD_MASS
        # fmt: off
        out = {"cable_length_m": float(self.x[i]), "cable_length_std_m": float(d[i]),
               "payload_mass_kg": float(self.x[j]), "payload_mass_std_kg": float(d[j])}
        for name, unit, a, b in (("wind_force", "n", k.NF, k.NF_WIND),
                                 ("air_velocity", "m_s", k.NF_WIND, k.NF_AIR)):
            if self.n_states >= b:
                out[f"{name}_{unit}"] = self.x[a:b].tolist()
                out[f"{name}_std_{unit}"] = d[a:b].tolist()
        # fmt: on
        return out

    @property
    def initialized(self) -> bool:
        return self.initialized_s is not None

    def estimate(self, t_s: float | None = None, with_covariance: bool = True) -> Estimate:
        """The state at ``t_s`` (default "now"): the fused state propagated over the rest.

        Raises
        ------
        EstimatorError
            Before initialization.
        """
        if self.initialized_s is None:
            raise EstimatorError("the estimator is not initialized yet")
        t = self.now_s if t_s is None else float(t_s)
        x = self.x.copy()
        P = self.P
        span = t - self.t_s
        if span > SAME_INSTANT_S:
            # Steps of up to two prediction steps: the state alone is cheap to predict
            # accurately (RK4), and the speeds are taken at each step's middle.
            n = max(1, math.ceil(span / (2.0 * self.config.max_step_s) - 1e-9))
            h = span / n
            speed = self.rotors.speed_tuple
            omegas = np.array([speed(self.t_s + (i + 0.5) * h) for i in range(n)])
            dts = np.empty(n)
            dts.fill(h)  # np.full's Python costs more than the fill
            if k.propagate_state(x, omegas, dts, self._mixer, self._params) != 0:
                x = self.x.copy()
            if with_covariance:
                P = self.P.copy()
                k.propagate_covariance(P, self._A, self._q, span)
        return Estimate(t, x[:N_STATES].copy(), P[:N_STATES, :N_STATES].copy(), self.t_s)

    def covariance(self, t_s: float | None = None) -> np.ndarray:
        """The covariance (16 x 16) of :meth:`estimate` at ``t_s`` (default "now") without
        propagating the state again (the flight logs it after the law has had the state).

        Raises
        ------
        EstimatorError
            Before initialization.
        """
        if self.initialized_s is None:
            raise EstimatorError("the estimator is not initialized yet")
        t = self.now_s if t_s is None else float(t_s)
        P = self.P
        span = t - self.t_s
        if span > SAME_INSTANT_S:
            P = self.P.copy()
            k.propagate_covariance(P, self._A, self._q, span)
        return P[:N_STATES, :N_STATES].copy()

    def convergence(self) -> str | None:
        """None once :meth:`converged`, else why not (one line)."""
        if self.initialized_s is None or self.now_s is None:
            return "not initialized"
        cfg = self.config
        ran = self.now_s - self.initialized_s
        if ran < cfg.converge_min_s:
            return f"running {ran:.2f} s of the {cfg.converge_min_s:g} s needed"
        reason = self.health()
        if reason is not None:
            return reason
        for name in self.required:
            st = self.sensors[name]
            if st.first_gated_s is not None or not st.nis_ratio <= _MAX_NIS_RATIO:
                return (f"{name} readings disagree with the estimate (mean NIS {st.nis_ratio:.1f}"
                        f" x their dof, at most {_MAX_NIS_RATIO:g}): is the noise configured for "
                        "them too small?")  # fmt: skip
        d = std_given(self.P, (k.CABLE_LENGTH, k.PAYLOAD_MASS), N_STATES)
        pos, ang = float(d[_PAYLOAD_POS].max()), float(d[_CABLE_ANGLES].max())
        if pos > cfg.converged_position_std_m or ang > cfg.converged_angle_std_rad:
            return (f"payload position std {pos * 100:.1f} cm (needs <= "
                    f"{cfg.converged_position_std_m * 100:.1f}), cable angle std "
                    f"{math.degrees(ang):.2f} deg (needs <= "
                    f"{math.degrees(cfg.converged_angle_std_rad):.2f})")  # fmt: skip
        return None

    def converged(self) -> bool:
        """Initialized for ``converge_min_s``, healthy, its readings consistent with it, and
        the standard deviations within bounds (:meth:`convergence` says why not)."""
        return self.convergence() is None

    def health(self) -> str | None:
        """None while the estimate is fit to fly on, else the first bound crossed (one line)."""
        if self.clock_fault is not None:
            return self.clock_fault
        if self.fault is not None:
            return self.fault
        if self.initialized_s is None or self.now_s is None:
            return "not initialized"
        cfg = self.config
        for name in self.required:
            st = self.sensors.get(name)
            if st is None:
                return f"no {name} readings"
            age = self.now_s - st.last_fused_s
            if age > cfg.max_sensor_age_s:
                why = ("every reading gated as an outlier" if st.first_gated_s is not None
                       else "silent or refused")  # fmt: skip
                return (f"{name} sensor not fused for {age:.2f} s ({why}; limit "
                        f"{cfg.max_sensor_age_s:g} s)")  # fmt: skip
        P = self.P
        pos = max_std(P, _PAYLOAD_POS)
        if not pos <= cfg.max_position_std_m:
            return (f"payload position std {pos * 100:.1f} cm beyond "
                    f"{cfg.max_position_std_m * 100:.1f} cm")  # fmt: skip
        ang = max_std(P, _CABLE_ANGLES)
        if not ang <= cfg.max_angle_std_rad:
            return (f"cable angle std {math.degrees(ang):.2f} deg beyond "
                    f"{math.degrees(cfg.max_angle_std_rad):.2f} deg")  # fmt: skip
        return None
