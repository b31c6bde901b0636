"""Live re-synthesis: a PARAM_VALUE that changes a physics parameter starts a synthesis in the
background (a thread, or the worker process of :func:`.gains_cache.resynthesis_worker`); its
gains are swapped into the running law bumplessly, with the reference's feed-forward and the
rotor limit of the new airframe, and the swap is logged.

:class:`LiveResynthesis` is the part of :class:`~quadpayload.bridge.flight.flight.Flight` that
does it (it uses the flight's parameters, law, mission, events and executor).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from quadpayload.bridge.flight import connection as link
from quadpayload.bridge.flight.outputs import px4_command_from_model
from quadpayload.firmware_params import PHYSICS_PARAMS, Airframe, QuadPayloadError


class LiveResynthesis:
    """Parameter changes -> re-synthesis -> gain swap, for a :class:`Flight`."""

    # -- live re-synthesis --------------------------------------------------------------
    def _on_param(self, msg: Any) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        name = name.rstrip("\x00")
        if name not in PHYSICS_PARAMS:
            return
        value = link.decode_param_value(msg)
        old = self.params.values.get(name)
        if old is not None and old[0] == value:
            return
        values = dict(self.params.values)
        values[name] = (value, int(msg.param_type))
        try:
            new_params = dataclasses.replace(self.params, values=values)
            airframe = new_params.airframe()
        except QuadPayloadError as exc:
            self._event("param_rejected", name=name, value=value, error=str(exc))
            return
        self.params = new_params
        self._event("param_changed", name=name, old=None if old is None else old[0],
                    value=value, airframe_hash=airframe.params_hash())  # fmt: skip
        if not self.resynthesize:
            self.say(f"{name} changed to {value:g}; live re-synthesis is off: gains kept")
            return
        self.say(f"{name} changed to {value:g}: re-synthesizing the {self.gains.design} gains")
        self._start_resynthesis(airframe)

    def _start_resynthesis(self, airframe: Airframe) -> None:
        # A newer change supersedes a running one: its result is checked against the airframe.
        from quadpayload.bridge.control.flight_designs import name_of

        self._pending = self._executor.submit(self.cache.get, name_of(self.gains), airframe)
        self._pending_started = self.clock()
        self._pending_airframe = airframe

    def _poll_resynthesis(self) -> None:
        if self._pending is None or not self._pending.done():
            return
        future, self._pending = self._pending, None
        took = self.clock() - self._pending_started
        try:
            result, cached = future.result()
        except Exception as exc:  # noqa: BLE001 - any failure keeps the old, valid gains
            self._event("resynthesis_failed", error=str(exc), took_s=took)
            self.say(f"re-synthesis failed, keeping the current gains: {exc}")
            return
        if result.airframe_hash != self.params.airframe().params_hash():
            return  # superseded by a later parameter change (its own synthesis is running)
        # The reference's feed-forward (hover speeds) and the rotor limit follow the new
        # airframe too; the swap absorbs the change of u_d, so the command does not jump.
        from quadpayload.sim.plant.model import Plant, hover

        airframe = self._pending_airframe
        plant = Plant.from_airframe(airframe)
        t_m = self.mission_time_s if self._t0 is not None else None
        shift = None
        if self._ref is not None and t_m is not None:
            new_ref, _ = self.mission.build(plant, self._start_m, tabulated=False)
            shift = new_ref.sample(t_m).u_d - self._ref.sample(t_m).u_d
            self._ref = new_ref
        self.law.set_gains(result.K, t_m, u_d_shift=shift)
        self.law.config = dataclasses.replace(self.law.config,
                                              omega_max_rad_s=airframe.omega_max_rad_s)  # fmt: skip
        self.gains = result
        self.airframe = airframe
        self.plant = self.trim_plant = plant
        self.hover_rad_s = hover(plant).u0
        self.hover_px4 = px4_command_from_model(self.hover_rad_s, airframe)
        self.gain_version += 1
        self._event("gains_swapped", airframe_hash=result.airframe_hash, took_s=took,
                    from_cache=cached, version=self.gain_version)  # fmt: skip
        self.say(f"gains swapped (re-synthesis took {took:.2f} s)")
