"""The ACC in the simulator: :class:`ACCController`, a scripted driver (:class:`Script`).

:class:`ACCController` is a :class:`safeacc.control.interface.Controller`, so
:func:`safeacc.sim.simulation.simulate` runs it like the paper's controllers; each
period it takes the scripted driver's input, steps the state machine
(:mod:`safeacc.acc.machine`) and runs the ACC layer (:mod:`safeacc.acc.layer`) around
the proved decision (:meth:`safeacc.control.controllers.SafeController.decide`).  What
it decided per period is in :attr:`ACCController.records`.
"""

from __future__ import annotations

from dataclasses import dataclass

from safeacc.acc import layer, machine
from safeacc.acc.machine import ACTIVE, DriverInput, Memory, State
from safeacc.control.controllers import MPCController, SafeController, measurements
from safeacc.control.interface import Command, MPCResult, Observation
from safeacc.core import safe_controller, switch
from safeacc.core.config import Config, validate
from safeacc.core.switch import MODE_NAMES

SENSOR_RANGE = 150.0
"""[m]: a lead beyond this gap is not detected (the monitor's default sensor_range)."""
BUTTONS = ("set", "resume", "cancel", "speed_up", "speed_down", "gap_button")
PRESS = 0.2
"""[s]: how long a scripted button press is held (two periods: the edge acts once)."""


@dataclass(frozen=True)
class Action:
    """One scripted driver action.

    ``kind``: "main_on", "main_off", a button of :data:`BUTTONS`, "brake" or "gas"
    (pedal held for ``duration`` [s] with the demand ``accel`` [m/s^2]).
    """

    time: float
    kind: str
    duration: float = PRESS
    accel: float = 0.0

    def __post_init__(self) -> None:
        kinds = ("main_on", "main_off", "brake", "gas", *BUTTONS)
        if self.kind not in kinds:
            raise ValueError(f"Action.kind must be one of {', '.join(kinds)}, got {self.kind!r}")
        if not self.time >= 0.0 or not self.duration > 0.0:
            raise ValueError(f"Action {self.kind}: time >= 0 and duration > 0 [s] required")


@dataclass(frozen=True)
class Script:
    """A scripted driver: the controls at each instant from a list of :class:`Action`."""

    actions: tuple[Action, ...] = ()

    def input(self, t: float) -> DriverInput:
        """The driver's controls at time ``t`` [s]."""
        main = False
        pressed: dict[str, bool] = dict.fromkeys(BUTTONS, False)
        brake = gas = False
        accel = 0.0
        eps = 1e-9
        for a in sorted(self.actions, key=lambda a: a.time):
            if a.time > t + eps:
                break
            held = t < a.time + a.duration - eps
            if a.kind == "main_on":
                main = True
            elif a.kind == "main_off":
                main = False
            elif held and a.kind in BUTTONS:
                pressed[a.kind] = True
            elif held and a.kind == "brake":
                brake, accel = True, a.accel
            elif held and a.kind == "gas":
                gas, accel = True, a.accel
        return DriverInput(
            main_switch=main, brake_pressed=brake, gas_pressed=gas, driver_accel=accel,
            **pressed,
        )  # fmt: skip


def script(*actions: tuple[float, str] | Action) -> Script:
    """A :class:`Script` from actions or (time [s], kind) pairs."""
    return Script(tuple(a if isinstance(a, Action) else Action(*a) for a in actions))


@dataclass(frozen=True)
class ACCRecord:
    """One period of the ACC (SI units)."""

    time: float
    state: State
    set_speed: float | None
    time_gap: float
    """[s] of the current setting."""
    target: bool
    request: float
    """[m/s^2] sent."""
    mode: str
    """The Switch's mode."""
    emergency: bool
    v_max: float
    driver: bool
    """The driver's demand was sent."""
    take_over: bool
    fcw: bool
    inside: bool


class ACCController:
    """The ACC with a scripted driver around the Hybrid Controller (module docstring).

    Args:
        config: the configuration (its ``[acc]`` section).
        driver: the scripted driver.
        sensor_range: [m] beyond which the lead is not detected.
    """

    def __init__(
        self, config: Config | None = None, driver: Script | None = None,
        sensor_range: float = SENSOR_RANGE,
    ) -> None:  # fmt: skip
        self.config = validate(config or Config())
        self.driver = driver or Script()
        self.sensor_range = sensor_range
        self.params = layer.LayerParams.from_config(self.config)
        self.mpc = MPCController(layer.mpc_config(self.config))
        self.safe = SafeController(self.config)
        self.reset()

    def reset(self) -> None:
        self.mpc.reset()
        self.safe.reset()
        self.memory: Memory = machine.initial(self.config.acc)
        self.records: list[ACCRecord] = []
        self._k = 0
        self._mode = switch.MPC
        self._last = 0.0
        self._estimate: Observation | None = None

    def _proposal(self, obs: Observation, target: bool, inp: DriverInput) -> MPCResult:
        p, mem = self.params, self.memory
        if mem.state not in ACTIVE:
            self._estimate = None
            return layer.driver_plan(p, inp, obs.ego_speed)
        self._estimate = filtered = layer.estimate(p, self._estimate, obs, self._last)
        ahead = layer.predict(p, filtered, self._last)
        res = self.mpc.solve(layer.advanced_observation(p, mem, ahead, target))
        res = layer.shape(p, res, obs.ego_speed)
        bnd, v_max = layer.vmax_of(p, measurements(obs))
        _, v_safe = safe_controller.safe_step(
            p.decision.ladder, self.safe.level, bnd.gap, bnd.lead_speed
        )
        return layer.hysteresis(p, res, self._mode, min(float(v_safe), v_max), v_max)

    def step(self, obs: Observation) -> Command:
        p = self.params
        t = self._k * p.period
        self._k += 1
        inp = self.driver.input(t)
        target = obs.gap <= self.sensor_range
        cond = layer.conditions(p, measurements(obs), target, fault=False)
        self.memory = mem = machine.step(self.memory, inp, cond, p.acc, p.period, p.max_speed)
        pending = self.safe.pending
        res = self._proposal(obs, target, inp)
        d = self.safe.decide(obs, res)
        sel = layer.select(p, mem, inp, d, res, pending, obs.ego_speed)
        if self.safe.pending:
            self.safe.pending = (sel.request, *self.safe.pending[1:])
        self._mode, self._last = int(d.mode), sel.request
        mode = MODE_NAMES[sel.mode]
        self.records.append(
            ACCRecord(
                time=t, state=mem.state, set_speed=mem.set_speed,
                time_gap=p.acc.time_gap(mem.time_gap_setting), target=target,
                request=sel.request, mode=mode, emergency=bool(d.emergency),
                v_max=float(d.v_max), driver=sel.driver, take_over=sel.take_over,
                fcw=sel.fcw, inside=cond.inside,
            )
        )  # fmt: skip
        return Command(
            target_speed=float(d.target),
            accel_request=sel.request,
            mode=mode,
            v_max=float(d.v_max),
            v_safe=float(d.v_safe),
            v_mpc=res.v_mpc,
            emergency=bool(d.emergency),
            solver_ok=res.ok,
            diagnostics={"acc_state": mem.state.name, "take_over": sel.take_over,
                         "fcw": sel.fcw},
        )  # fmt: skip
