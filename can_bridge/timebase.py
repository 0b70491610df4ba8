"""Sample times on the bus: the ``SampleTime`` signal of LeadObject and EgoState.

A sender stamps each frame with the instant its values were sampled, in milliseconds of
the vehicle's synchronised time base, rounded down, modulo 65536 ms (a 16-bit signal; it
wraps every 65.536 s).  The stamp serves two purposes (see the
DBC's file comment):

* a *freshness value*: E2E Profile 2's 4-bit alive counter repeats after 16 frames, so a
  stream that replays the last 16 genuine frames continues the counter seamlessly; its
  stamps, however, go back in time.  The monitor's receiver
  (:class:`safeacc.can_bridge.receiver.Receiver`) refuses a frame whose stamp is not
  newer than the last accepted one (``NOT_FRESH``) or lies in the future
  (``FROM_FUTURE``): the time-based freshness value of AUTOSAR SecOC;
* the *sample time*: the monitor counts the age of every input from it against the
  declared latency, and aligns two frames sampled at different instants.

A stamp is turned back into an instant on the receiver's clock by :func:`instant`: the
instant with that stamp nearest to "now", so within half the wrap (32.768 s).  A frame
is judged once, when it is received, and its instant kept: a frame received more than
32.768 s after its sample would look like one from the future, and is refused.

The 16-bit stamp wraps every 65.536 s, so on its own it cannot tell a frame from one
recorded a whole wrap earlier.  The full freshness value is the sample time in ms on
the time base (:func:`epoch` and the stamp), which does not repeat; the frame carries
only its low 16 bits and the E2E CRC covers the rest (``can_bridge.codec``), as SecOC
does with a truncated freshness value under its MAC.  A frame replayed a whole wrap (or
any number of wraps) later is checked against the epoch of "now" and fails its CRC, or
its MAC under the authenticated profile (:mod:`safeacc.can_bridge.secoc`).  Without a
MAC the CRC is 8 bits: 1 replayed frame in 256 passes it by chance, and is then left to
the sequence checks and the plausibility observers.
"""

from __future__ import annotations

import math

SAMPLE_TIME_SIGNAL = "SampleTime"
"""Name of the sample-time signal [ms, 16 bits]."""
STEPS = 65536
"""Stamps count milliseconds modulo this."""
RESOLUTION = 0.001
"""[s]: one stamp step.  The sample instant lies in [stamp, stamp + RESOLUTION)."""
_PER_SECOND = 1000
_HALF = STEPS // 2
_SLACK = 1e-6  # [steps]: float representation of instants on a step (0.1 * 3 > 0.3)


def _steps(t: float) -> int:
    return math.floor(t * _PER_SECOND + _SLACK)


def stamp(t: float) -> float:
    """The ``SampleTime`` value [ms] of instant ``t`` [s]: rounded down, modulo 65536.
    ``t`` is on the shared time base (``time.time()`` on one machine, the simulated time
    in lock-step)."""
    return float(_steps(t) % STEPS)


def _raw(sample_time: float) -> int:
    return round(float(sample_time)) % STEPS


def instant(sample_time: float, now: float) -> float:
    """The instant [s] with stamp ``sample_time`` [ms] nearest to ``now`` [s].

    The result lies within 32.768 s of ``now``; it is the *start* of the stamped
    millisecond, so the true sample instant (on the sender's clock) is in ``[result,
    result + RESOLUTION)``.
    """
    now_steps = _steps(now)
    behind = (now_steps - _raw(sample_time) + _HALF) % STEPS - _HALF
    return (now_steps - behind) / _PER_SECOND


def epoch_of(sample_time: float, now: float) -> int:
    """The epoch (:func:`epoch`) of the instant with stamp ``sample_time`` [ms] nearest to
    ``now`` [s] (:func:`instant`), computed on whole steps."""
    now_steps = _steps(now)
    behind = (now_steps - _raw(sample_time) + _HALF) % STEPS - _HALF
    return max((now_steps - behind) // STEPS, 0)


def epoch(t: float) -> int:
    """The freshness epoch of instant ``t`` [s]: how many times SampleTime has wrapped on
    the time base by then, ``floor(t [ms] / 65536)``.  With the stamp it makes the full
    freshness value (the sample time in ms), which never repeats on the time base; the
    frame carries only the stamp, and its CRC (or MAC) covers the epoch (the DBC's file
    comment), so a frame replayed a whole wrap later fails its check.  0 before the time
    base's start (a stamp shifted before t = 0)."""
    return max(_steps(t) // STEPS, 0)


def newer(a: float, b: float) -> bool:
    """True when stamp ``a`` [ms] is later than stamp ``b`` (by less than half the wrap)."""
    return 0 < (_raw(a) - _raw(b)) % STEPS < _HALF
