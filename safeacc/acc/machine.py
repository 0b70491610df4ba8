"""The ACC state machine of ISO 15622 (with the full-speed-range states of ISO 22179).

States (:class:`State`)::

    OFF --main switch on--> STANDBY --set / resume, conditions hold--> ACTIVE
    ACTIVE = SPEED (speed control) | FOLLOW (time-gap control) | HOLD (standstill)
    ACTIVE --accelerator--> OVERRIDE --released--> ACTIVE
    ACTIVE, OVERRIDE --brake pedal / cancel / fault--> STANDBY
    any --main switch off--> OFF

* **Engage** (STANDBY -> ACTIVE) only when the conditions hold (:class:`Conditions`):
  the brake pedal is released, no fault withholds the system, the engagement speed is
  allowed, and the state is inside the proved invariant (``Conditions.inside``, the
  measured speed below v_max: from there every request in [-b, a_m] is admissible,
  obligation 6a).  ``set`` takes the current speed (at least ``acc.set_speed_min``) as the
  set speed; ``resume`` the remembered one.
* **SPEED <-> FOLLOW** follows target detection (a valid LeadObject within the sensor
  range).
* **HOLD**: an active ACC whose car came to a stop behind a target that does not
  depart holds it (``acc.hold_brake``); it
  drives off again by the driver's set / resume, or by itself when the target departs
  within ``acc.auto_resume_time`` of stopping (ISO 22179's automatic resume after a
  short stop).
* **Override**: while the accelerator is pressed the driver's demand is applied (the
  system does not brake against the driver, unless the driver leaves the invariant:
  :mod:`safeacc.acc.layer`); on release the ACC is active again.
* **Brake pedal** and **cancel** go to STANDBY and keep the set speed for resume; a
  **fault** (a :data:`safeacc.monitor.loop.WITHHOLD` bit) goes to STANDBY with a
  take-over request; **main switch off** goes to OFF and forgets the set speed.

Buttons are edges: a button held for several periods acts once, on the period it is
first seen pressed (:func:`step` keeps the previous input).  The set speed changes by
``acc.set_speed_step`` per press of + or - while engaged, within [set_speed_min,
mpc.max_speed]; the time-gap button cycles through ``acc.time_gaps``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import IntEnum

from safeacc.core.acc_config import ACCConfig


class State(IntEnum):
    """The ACC state; the values are the DBC's AccStatus.State codes."""

    OFF = 0
    STANDBY = 1
    SPEED = 2
    FOLLOW = 3
    HOLD = 4
    OVERRIDE = 5


ACTIVE = frozenset({State.SPEED, State.FOLLOW, State.HOLD})
"""The states in which the system controls the car (OVERRIDE: the driver does)."""
ENGAGED = ACTIVE | {State.OVERRIDE}
"""The states with a set speed in force."""
STANDSTILL_SPEED = 0.1
"""[m/s]: below this measured speed the car is at a standstill."""
DEPART_SPEED = 0.5
"""[m/s]: a target moving faster than this has departed (automatic resume from HOLD)."""


@dataclass(frozen=True)
class DriverInput:
    """The driver's controls in one period (the DBC's DriverInput)."""

    main_switch: bool = False
    set: bool = False
    """Set: engage at the current speed."""
    resume: bool = False
    """Resume: engage at the remembered set speed; drive off from HOLD."""
    cancel: bool = False
    speed_up: bool = False
    """Set speed + one step."""
    speed_down: bool = False
    """Set speed - one step."""
    gap_button: bool = False
    """Next time-gap setting (cyclic)."""
    brake_pressed: bool = False
    gas_pressed: bool = False
    driver_accel: float = 0.0
    """[m/s^2]: the acceleration the driver's pedals demand (negative: braking)."""


@dataclass(frozen=True)
class Conditions:
    """What the machine is told about the car each period."""

    speed: float
    """Measured ego speed [m/s]."""
    target: bool
    """A target (lead object) is detected."""
    target_departing: bool
    """The target is moving away from a stopped ego (lead speed above DEPART_SPEED)."""
    inside: bool
    """The state is inside the proved invariant (engagement allowed)."""
    fault: bool
    """A fault withholds the system."""


@dataclass(frozen=True)
class Memory:
    """The machine's state between periods."""

    state: State = State.OFF
    set_speed: float | None = None
    """[m/s], None before the first set."""
    time_gap_setting: int = 0
    stopped_for: float = 0.0
    """[s]: time held at standstill in HOLD."""
    previous: DriverInput = DriverInput()
    take_over: bool = False
    """True in the period the machine disengaged on a fault."""


def initial(acc: ACCConfig) -> Memory:
    """The machine at power-on: OFF, the default time-gap setting."""
    return Memory(time_gap_setting=acc.time_gap_default)


def _active(c: Conditions) -> State:
    """The active sub-state for the conditions: HOLD when stopped behind a target that
    does not depart, else FOLLOW with a target and SPEED without."""
    if c.speed < STANDSTILL_SPEED and c.target and not c.target_departing:
        return State.HOLD
    return State.FOLLOW if c.target else State.SPEED


def step(
    mem: Memory, inp: DriverInput, c: Conditions, acc: ACCConfig, period: float, max_speed: float
) -> Memory:
    """The machine's next memory from the driver's input and the conditions.

    ``period`` [s] is control.period, ``max_speed`` [m/s] mpc.max_speed (the largest
    set speed).  Pure: the same arguments give the same result.
    """
    prev = mem.previous

    def pressed(name: str) -> bool:
        return bool(getattr(inp, name)) and not bool(getattr(prev, name))

    out = dataclasses.replace(mem, previous=inp, take_over=False)
    if not inp.main_switch:
        return dataclasses.replace(out, state=State.OFF, set_speed=None, stopped_for=0.0)
    if mem.state == State.OFF:
        return dataclasses.replace(
            out, state=State.STANDBY, time_gap_setting=acc.time_gap_default, stopped_for=0.0
        )
    if pressed("gap_button"):
        out = dataclasses.replace(
            out, time_gap_setting=(mem.time_gap_setting + 1) % len(acc.time_gaps)
        )
    if mem.state == State.STANDBY:
        can_engage = (
            not inp.brake_pressed
            and not c.fault
            and c.inside
            and (acc.engage_speed_max <= 0.0 or c.speed <= acc.engage_speed_max)
        )
        set_speed = None
        if pressed("set"):
            set_speed = min(max(c.speed, acc.set_speed_min), max_speed)
        elif pressed("resume") and mem.set_speed is not None:
            set_speed = mem.set_speed
        if can_engage and set_speed is not None:
            state = State.OVERRIDE if inp.gas_pressed else _active(c)
            return dataclasses.replace(out, state=state, set_speed=set_speed, stopped_for=0.0)
        return out
    # Engaged (SPEED, FOLLOW, HOLD, OVERRIDE).
    if inp.brake_pressed or pressed("cancel"):
        return dataclasses.replace(out, state=State.STANDBY, stopped_for=0.0)
    if c.fault:
        return dataclasses.replace(out, state=State.STANDBY, stopped_for=0.0, take_over=True)
    assert mem.set_speed is not None
    set_speed = mem.set_speed
    if pressed("speed_up"):
        set_speed = min(set_speed + acc.set_speed_step, max_speed)
    if pressed("speed_down"):
        set_speed = max(set_speed - acc.set_speed_step, acc.set_speed_min)
    out = dataclasses.replace(out, set_speed=set_speed)
    if inp.gas_pressed:
        return dataclasses.replace(out, state=State.OVERRIDE, stopped_for=0.0)
    if mem.state == State.HOLD:
        stopped = mem.stopped_for + period
        driver = pressed("resume") or pressed("set")
        auto = c.target_departing and stopped <= acc.auto_resume_time
        if (driver or auto) and c.inside:
            return dataclasses.replace(
                out, state=State.FOLLOW if c.target else State.SPEED, stopped_for=0.0
            )
        return dataclasses.replace(out, state=State.HOLD, stopped_for=stopped)
    return dataclasses.replace(out, state=_active(c), stopped_for=0.0)
