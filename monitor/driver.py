"""The ACC's driver messages in the monitor (issue 14): ``DriverInput`` in, ``AccStatus`` out.

:class:`DriverLink` is the monitor's ACC (``Monitor(..., acc=True)``): each period it
reads the new ``DriverInput`` frames (accepted by the codec's E2E checks, then by the
monitor's freshness check on their ``SampleTime``, like LeadObject and EgoState), steps
the state machine (:mod:`safeacc.acc.machine`), tells the loop what to ask the advanced
controller (:meth:`DriverLink.observation`: the driver's references, or nothing outside
an ACTIVE state), turns the answer into the plan for the proved decision
(:meth:`DriverLink.plan`), chooses the request sent (:meth:`DriverLink.select`, which
lowers the decision's request to the ACC's comfort proposal or passes the driver's
admissible demand, :func:`safeacc.acc.layer.select`), and gives the ``AccStatus``
signals (:meth:`DriverLink.status`).

A ``DriverInput`` not renewed for ``monitor.stale_periods`` periods (or never received)
is a fault for the ACC: the monitor cannot see the brake pedal, so an engaged ACC
disengages with a take-over request, and the input is taken as "buttons and pedals
released".  Any fault bit of :data:`safeacc.monitor.loop.WITHHOLD` but FaultLead does the
same.  FaultLead (an implausible lead stream: among others a gap that grows faster than
the lead can drive away, which is what a cut-out looks like from a sender whose
``TrackId`` does not change) withholds the advanced
controller as before, and the proved decision drives on the plausibility check's
corrected gap, but the ACC stays engaged: when the fault clears it follows the new
target, or resumes towards the set speed, without the driver.

:class:`DriverSender` is the driver's side on the bus for bus-sim: a
:class:`safeacc.monitor.faults.Fault` that adds one ``DriverInput`` per period from a
:class:`safeacc.acc.controller.Script`, stamped like the period's sensor frames.
``python -m safeacc.monitor.driver "0:main_on 1:set 3:speed_up" --channel vcan0`` plays
a script on a real bus (:func:`send_script`).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import can

from safeacc.acc import layer, machine
from safeacc.acc.controller import Action, Script
from safeacc.acc.machine import ACTIVE, DriverInput, State
from safeacc.can_bridge import Codec, database, open_bus, stamp
from safeacc.control.interface import MPCResult, Observation
from safeacc.core import safe_controller
from safeacc.core.config import Config
from safeacc.core.hybrid import Decision
from safeacc.core.uncertainty import Measured
from safeacc.monitor.faults import Fault, values
from safeacc.monitor.inputs import Frame
from safeacc.monitor.options import MonitorOptions

acc_mpc_config = layer.mpc_config
"""The configuration of the monitor's MPC worker with the ACC (the ACC's weights)."""

FIELDS = {
    "main_switch": "MainSwitch",
    "set": "SetButton",
    "resume": "ResumeButton",
    "cancel": "CancelButton",
    "speed_up": "SpeedUpButton",
    "speed_down": "SpeedDownButton",
    "gap_button": "GapButton",
    "brake_pressed": "BrakePressed",
    "gas_pressed": "GasPressed",
}
"""DriverInput's flag signals by :class:`safeacc.acc.machine.DriverInput` field."""
RELEASED = DriverInput()
"""The input taken while DriverInput is stale: everything released."""


def signals_of(inp: DriverInput, sample_time: float) -> dict[str, float | int]:
    """The DriverInput signals of ``inp`` with ``SampleTime`` [ms]."""
    out: dict[str, float | int] = {sig: int(bool(getattr(inp, f))) for f, sig in FIELDS.items()}
    out["DriverAccel"] = inp.driver_accel
    out["SampleTime"] = sample_time
    return out


def input_of(signals: dict[str, float | int | str]) -> DriverInput:
    """The :class:`DriverInput` of decoded DriverInput signals."""
    flags = {f: int(signals[sig]) == 1 for f, sig in FIELDS.items()}
    return DriverInput(driver_accel=float(signals["DriverAccel"]), **flags)


# Counters like MonitorStats and sim.batch.qp.QPStats, alike in shape only: each counts
# its own events, nothing to share.
@dataclass
class DriverStats:
    """Counters of the monitor's ACC."""

    frames: int = 0
    """DriverInput frames accepted."""
    stale_periods: int = 0
    """Periods with a stale (or no) DriverInput."""
    engagements: int = 0
    take_over_periods: int = 0
    fcw_periods: int = 0
    driver_periods: int = 0
    """Periods in which the driver's own demand was sent."""
    states: dict[str, int] = field(default_factory=dict)
    """Periods per ACC state."""


@dataclass(frozen=True)
class DriverRecord:
    """One period of the monitor's ACC (SI units)."""

    time: float
    state: State
    set_speed: float | None
    time_gap: float
    gap_target: float
    target: bool
    request: float
    take_over: bool
    fcw: bool
    driver: bool


class DriverLink:
    """The ACC in the monitor (module docstring)."""

    def __init__(self, config: Config, options: MonitorOptions) -> None:
        self.params = layer.LayerParams.from_config(config)
        self._stale = options.stale_periods * config.control.period
        self.memory = machine.initial(config.acc)
        self.stats = DriverStats()
        self.records: deque[DriverRecord] = deque(maxlen=options.history)
        self._input: tuple[DriverInput, float] | None = None
        self._last = 0.0  # the request sent last period [m/s^2]
        self._mode = 0
        self._target = False
        self._inp = RELEASED
        self._speed = 0.0
        self._time = 0.0
        self._selection: layer.Selection | None = None
        self._estimate: Observation | None = None

    def begin(
        self,
        frames: Sequence[tuple[Frame, float | None]],
        now: float,
        m: Measured,
        target: bool,
        fault: bool,
        age: float,
    ) -> None:
        """Take this period's DriverInput frames the monitor's receiver accepted (each with
        its instant), then step the state machine on the decision's measurements ``m``;
        ``target``: a valid LeadObject; ``fault``: a fault the ACC disengages on (module
        docstring)."""
        for frame, t in frames:
            if t is not None:
                self._input = (input_of(frame.signals), t)
                self.stats.frames += 1
        stale = self._input is None or now - self._input[1] > self._stale + 1e-9
        if stale:
            self.stats.stale_periods += 1
        inp = RELEASED if stale or self._input is None else self._input[0]
        if stale and self._input is not None:  # the main switch as last seen
            inp = dataclasses.replace(RELEASED, main_switch=self._input[0].main_switch)
        p = self.params
        cond = layer.conditions(p, m, target, fault or stale, age)
        before = self.memory.state
        self.memory = machine.step(self.memory, inp, cond, p.acc, p.period, p.max_speed)
        if before not in machine.ENGAGED and self.memory.state in machine.ENGAGED:
            self.stats.engagements += 1
        self._inp, self._target, self._speed, self._time = inp, target, float(m.ego_speed), now

    def observation(self, obs: Observation) -> Observation | None:
        """What to ask the advanced controller for the plain observation ``obs``: the
        driver's references in an ACTIVE state, None (do not ask) otherwise."""
        if self.memory.state not in ACTIVE:
            self._estimate = None
            return None
        self._estimate = layer.estimate(self.params, self._estimate, obs, self._last)
        ahead = layer.predict(self.params, self._estimate, self._last)
        return layer.advanced_observation(self.params, self.memory, ahead, self._target)

    def plan(
        self, result: MPCResult | None, m: Measured, age: float, level: int
    ) -> MPCResult | None:
        """The plan for the decision: the advanced answer within the comfort limits and
        with the hysteresis (ACTIVE; None when there is no answer), or the driver's
        demand (OFF, STANDBY, OVERRIDE)."""
        p = self.params
        if self.memory.state not in ACTIVE:
            return layer.driver_plan(p, self._inp, self._speed)
        if result is None:
            return None
        res = layer.shape(p, result, self._speed)
        bnd, v_max = layer.vmax_of(p, m, age)
        _, v_safe = safe_controller.safe_step(p.decision.ladder, level, bnd.gap, bnd.lead_speed)
        return layer.hysteresis(p, res, self._mode, min(float(v_safe), v_max), v_max)

    def select(
        self, d: Decision, plan: MPCResult | None, pending: Sequence[float], warn: bool = False
    ) -> layer.Selection:
        """The request to send (:func:`safeacc.acc.layer.select`); ``pending``: the
        requests before this period's decision; ``warn``: the car ahead left the declared
        class (``lead_brake``), so the take-over request and the forward-collision warning
        are set whatever the selection (the ACC stays engaged: the proved decision brakes
        without the credit)."""
        p = self.params
        proposal = plan or MPCResult(False, 0.0, 0.0, "none", 0, 0.0)
        sel = layer.select(p, self.memory, self._inp, d, proposal, pending, self._speed)
        if warn:
            sel = dataclasses.replace(sel, take_over=True, fcw=True)
        self._selection = sel
        self._mode = int(d.mode)
        self._last = sel.request
        s = self.stats
        s.take_over_periods += sel.take_over
        s.fcw_periods += sel.fcw
        s.driver_periods += sel.driver
        name = self.memory.state.name
        s.states[name] = s.states.get(name, 0) + 1
        mem = self.memory
        self.records.append(
            DriverRecord(
                time=self._time, state=mem.state, set_speed=mem.set_speed,
                time_gap=p.acc.time_gap(mem.time_gap_setting), gap_target=self.gap_target(),
                target=self._target, request=sel.request, take_over=sel.take_over,
                fcw=sel.fcw, driver=sel.driver,
            )
        )  # fmt: skip
        return sel

    def sent(self, request: float) -> None:
        """The request actually sent [m/s^2] (quantised, or lowered by the fallback rule)."""
        self._last = request

    def gap_target(self) -> float:
        """The gap [m] the ACC asks for at the current speed."""
        return layer.gap_reference(self.params, self.memory.time_gap_setting, self._speed)

    def status(self) -> dict[str, float | int | str]:
        """The AccStatus signals of this period."""
        mem, sel = self.memory, self._selection
        return {
            "State": mem.state.name,
            "SetSpeed": mem.set_speed or 0.0,
            "TimeGap": self.params.acc.time_gap(mem.time_gap_setting),
            "TargetDetected": int(self._target),
            "TakeOverRequest": int(sel.take_over) if sel else int(mem.take_over),
            "FCW": int(sel.fcw) if sel else 0,
            "TimeGapSetting": mem.time_gap_setting,
            "DriverDemand": int(sel.driver) if sel else 0,
            "GapTarget": min(self.gap_target(), 655.35),
        }


@dataclass
class DriverSender(Fault):
    """The driver on the bus for bus-sim: one DriverInput per period from ``script``,
    stamped with the period's EgoState SampleTime (none in a period without one; a
    :class:`safeacc.monitor.faults.Fault` that adds a frame)."""

    script: Script = field(default_factory=Script)
    period: float = 0.1
    """[s]: control.period (the script's time of period k is k period)."""

    def __post_init__(self) -> None:
        self._codec = Codec()

    def reset(self) -> None:
        self._codec = Codec()

    def apply_in_window(self, period: int, frames: list[can.Message]) -> list[can.Message]:
        ego = database().get_message_by_name("EgoState").frame_id
        stamp = next((values(f)["SampleTime"] for f in frames if f.arbitration_id == ego), None)
        if stamp is None:
            return frames
        inp = self.script.input(period * self.period)
        # the CRC covers the stamp's epoch: the period's instant (else epoch 0, refused
        # after the first 65.536 s of the time base, and at once on the wall clock)
        frame = self._codec.encode("DriverInput", signals_of(inp, float(stamp)), sampled=self.at)
        return [*frames, frame]


def parse_script(text: str) -> Script:
    """A :class:`Script` from ``"TIME:KIND[:DURATION[:ACCEL]] ..."`` (seconds, m/s^2), e.g.
    ``"0:main_on 1:set 3:speed_up 8:gas:2:1.0 12:brake:1:-2"``; ValueError naming the bad
    item."""
    actions = []
    for item in text.split():
        parts = item.split(":")
        try:
            numbers = [float(x) for x in parts[2:]]
            actions.append(Action(float(parts[0]), parts[1], *numbers))
        except (IndexError, ValueError, TypeError) as exc:
            raise ValueError(f"driver script item {item!r}: {exc}") from None
    return Script(tuple(actions))


def send_script(bus: can.BusABC, drive: Script, duration: float, period: float = 0.1) -> int:
    """Play ``drive`` on ``bus`` in real time: one DriverInput per ``period`` [s] for
    ``duration`` [s], stamped with ``time.time()``; the number of frames sent."""
    codec, start = Codec(), time.monotonic()
    count = int(duration / period + 1e-9) + 1
    for k in range(count):
        delay = start + k * period - time.monotonic()
        if delay > 0.0:
            time.sleep(delay)
        inp, now = drive.input(k * period), time.time()
        bus.send(codec.encode("DriverInput", signals_of(inp, stamp(now)), sampled=now))
    return count


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m safeacc.monitor.driver``: press the ACC's buttons on a bus (e.g. vcan0
    with a ``safeacc monitor`` whose Monitor runs with ``acc=True``)."""
    parser = argparse.ArgumentParser(prog="python -m safeacc.monitor.driver", description=(
        "Send DriverInput frames (E2E-protected, stamped) from a scripted driver."))  # fmt: skip
    parser.add_argument("script", help='e.g. "0:main_on 1:set 3:speed_up 8:gas:2:1.0"')
    parser.add_argument("--interface", default="socketcan")
    parser.add_argument("--channel", default="vcan0")
    parser.add_argument("--duration", type=float, default=30.0, help="[s]")
    args = parser.parse_args(argv)
    try:
        drive = parse_script(args.script)
    except ValueError as exc:
        parser.error(str(exc))
    with open_bus(args.interface, args.channel) as bus:
        sent = send_script(bus, drive, args.duration)
    print(f"sent {sent} DriverInput frames on {args.channel}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
