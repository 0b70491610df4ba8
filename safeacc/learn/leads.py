"""Where the learned controller's episodes come from, and what it never trains on.

Lead sources (the environment's ``lead`` option, :data:`LEADS`):

* ``paper``: the paper's sinusoid v_a = A sin(2 pi t / T) + 12 m/s (section 3), with A
  in [0, 12] m/s and T in [10, 30] s drawn uniformly, half of them with the sudden brake
  at 1.25 T at 4-12 m/s^2 (the out-of-nominal scenarios), from the paper's start (10 m,
  at rest);
* the falsifier's families (:mod:`safeacc.falsify.families`: ``sinusoid``, ``piecewise``,
  ``stop_and_go``, ``cruise_brake``, ``cut_in``, ``drive_cycle``), their unit-cube point
  drawn from the episode's generator, from start states inside the Hybrid's invariant;
  ``drive_cycle`` windows come from the *training* cycles only;
* ``mixed``: each episode one of the above, uniformly.

The split (what the study tests on, :mod:`safeacc.learn.study`):

* drive cycles are split by *driver* (the recorded cycles of one vehicle share a
  driver and roads, so a trip of a training driver would not be held out): the group of
  ``cmap_<vehicle>_<n>_<date>_tripK`` is ``cmap_<vehicle>_<n>``, every other cycle is
  its own group, and a group is held out when crc32(group) % 3 == 0 (a hash, so adding
  cycles never moves another between the sets).  On the 55 cycles: 13 held out
  (two drivers' 11 trips, hwfet, us06), 42 for training;
* the falsifier's families: training draws its points from
  ``numpy.random.default_rng([TRAIN_STREAM, seed, episode])``; the study uses the
  campaign's own ``families.sample(TEST_SEED, i)`` (``default_rng([TEST_SEED, i])``),
  another stream;
* Euro NCAP's AEB Car-to-Car Rear tests (:func:`ccr_scenarios`), never trained on.
"""

from __future__ import annotations

import dataclasses
import re
import zlib
from collections.abc import Sequence

import numpy as np

from safeacc.core.config import Config
from safeacc.falsify import families
from safeacc.falsify.families import Context, Cycle
from safeacc.sim import scenarios
from safeacc.sim.scenarios import Scenario, ScenarioError
from safeacc.sim.world import SENSOR_KINDS, Road, World

FAMILY_LEADS = tuple(families.FAMILIES)
"""The falsifier's families, as lead sources."""
LEADS = ("paper", *FAMILY_LEADS, "mixed")
WORLDS = ("model", "inside", "random")
"""``model``: the world is the controller's model; ``inside``: :func:`declared` (every
declared bound at once, a random sensor kind and the largest or smallest lag);
``random``: :func:`declared` with the lag drawn in the declared range, the latency
in [0, uncertainty.latency] and the sensor kind drawn (none, uniform, bias,
adversarial)."""
TRAIN_STREAM = 18_001
"""First word of the training episodes' generator seeds."""
TEST_SEED = 18_002
"""The seed of the study's falsification-family scenarios."""
KMH = 1.0 / 3.6
"""[m/s] per km/h."""


def cycle_group(name: str) -> str:
    """The driver group of a drive cycle (module docstring)."""
    m = re.match(r"(cmap_\d+_\d+)_", name)
    return m.group(1) if m else name


def held_out(name: str) -> bool:
    """True when the drive cycle ``name`` is in the test set."""
    return zlib.crc32(cycle_group(name).encode()) % 3 == 0


def split_cycles(cycles: Sequence[Cycle]) -> tuple[tuple[Cycle, ...], tuple[Cycle, ...]]:
    """(training cycles, held-out cycles)."""
    train = tuple(c for c in cycles if not held_out(c.name))
    test = tuple(c for c in cycles if held_out(c.name))
    return train, test


def paper_lead(rng: np.random.Generator) -> Scenario:
    """A random scenario of the paper's kind (module docstring)."""
    amplitude = float(rng.uniform(0.0, 12.0))
    period = float(rng.uniform(10.0, 30.0))
    if rng.random() < 0.5:
        return scenarios.sinusoid(amplitude, period)
    return scenarios.sudden_brake(amplitude, period, float(rng.uniform(4.0, 12.0)))


def draw_lead(lead: str, rng: np.random.Generator, ctx: Context) -> Scenario:
    """One episode's scenario from source ``lead`` (:data:`LEADS`); ``ctx.cycles`` are the
    cycles ``drive_cycle`` may use (the training ones)."""
    if lead == "mixed":
        usable = [s for s in LEADS[:-1] if s != "drive_cycle" or ctx.cycles]
        lead = usable[int(rng.integers(len(usable)))]
    if lead == "paper":
        return paper_lead(rng)
    if lead not in FAMILY_LEADS:
        raise ScenarioError(f"lead must be one of {', '.join(LEADS)}, got {lead!r}")
    n = len(families.parameters(lead, ctx))
    return families.decode(lead, rng.random(n).tolist(), ctx).scenario()


def declared(config: Config, sensor: str, lag: str, seed: int = 0) -> World:
    """:meth:`World.inside` with a constant lag (``lag`` "max" or "min") on a flat road with
    unlimited friction: the declared worlds the shipped weights were trained and studied
    in.  The changing lag, the grade and the friction bound that :meth:`World.inside`
    also sets (issue 13) came after; they are not in the training distribution (the
    Switch's proof covers them for any proposal, the policy's behaviour there is not
    studied)."""
    return dataclasses.replace(World.inside(config, sensor=sensor, lag=lag, seed=seed),
                               road=Road())  # fmt: skip


def draw_world(world: str, rng: np.random.Generator, config: Config) -> World:
    """One episode's world of kind ``world`` (:data:`WORLDS`)."""
    if world == "model":
        return World()
    seed = int(rng.integers(2**31))
    if world == "inside":
        kind = SENSOR_KINDS[1 + int(rng.integers(len(SENSOR_KINDS) - 1))]
        return declared(config, kind, "max" if rng.random() < 0.5 else "min", seed)
    if world != "random":
        raise ValueError(f"world must be one of {', '.join(WORLDS)}, got {world!r}")
    u = config.uncertainty
    base = declared(config, SENSOR_KINDS[int(rng.integers(len(SENSOR_KINDS)))], "max", seed)
    return dataclasses.replace(
        base,
        actuator_lag=float(rng.uniform(u.actuator_lag_min, u.actuator_lag_max)),
        latency=float(rng.uniform(0.0, u.latency)),
        latency_model="random" if rng.random() < 0.5 else "fixed",
        latency_seed=seed + 1,
    )


def episode_rng(seed: int, episode: int) -> np.random.Generator:
    """The generator of training episode ``episode`` of run ``seed``."""
    return np.random.default_rng([TRAIN_STREAM, seed, episode])


# --- Euro NCAP Car-to-Car Rear ------------------------------------------------------

CCR_TTC = 4.0
"""[s]: the start of each run at a time-to-collision of 4 s (the protocol's start)."""
CCRS_SPEEDS = tuple(range(10, 85, 5))
"""[km/h]: CCRs, the ego approaching a stationary car, 10-80 km/h in 5 km/h steps."""
CCRM_SPEEDS = tuple(range(30, 85, 5))
"""[km/h]: CCRm, the ego approaching a car at 20 km/h, 30-80 km/h in 5 km/h steps."""
CCRM_TARGET = 20.0
"""[km/h]."""
CCRB_SPEED = 50.0
"""[km/h]: CCRb, both cars at 50 km/h, then the car ahead brakes."""
CCRB_GAPS = (12.0, 40.0)
"""[m]: CCRb headways."""
CCRB_DECELS = (2.0, 6.0)
"""[m/s^2]: CCRb decelerations of the car ahead."""
CCRB_BRAKE_TIME = 2.0
"""[s]: steady following before the car ahead brakes."""
CCR_DURATION = 30.0
"""[s]: every run (long enough for both cars to settle or stop)."""


def _steady(name: str, lead_kmh: float, ego_kmh: float, gap: float) -> Scenario:
    lead = lead_kmh * KMH
    prof = scenarios.from_profile(
        [0.0, CCR_DURATION], [lead, lead], initial_gap=gap, initial_ego_speed=ego_kmh * KMH,
        name=name,
    )  # fmt: skip
    return dataclasses.replace(prof, kind="ccr")


def ccr_scenarios() -> list[Scenario]:
    """Euro NCAP AEB Car-to-Car Rear (TEST PROTOCOL - AEB Car-to-Car systems, v4.x, the
    CCRs, CCRm and CCRb scenarios; full overlap, the longitudinal part only): 15 CCRs, 11
    CCRm and 4 CCRb runs, each starting at a time-to-collision of :data:`CCR_TTC` (CCRs,
    CCRm) or at the protocol's headway (CCRb), the ego at its test speed."""
    out = [_steady(f"CCRs {v} km/h", 0.0, v, CCR_TTC * v * KMH) for v in CCRS_SPEEDS]
    out += [
        _steady(f"CCRm {v} km/h", CCRM_TARGET, v, CCR_TTC * (v - CCRM_TARGET) * KMH)
        for v in CCRM_SPEEDS
    ]
    for gap in CCRB_GAPS:
        for decel in CCRB_DECELS:
            sc = scenarios.sudden_brake(
                0.0, 1.0, decel, brake_time=CCRB_BRAKE_TIME, base_speed=CCRB_SPEED * KMH,
                duration=CCR_DURATION, initial_gap=gap, initial_ego_speed=CCRB_SPEED * KMH,
            )  # fmt: skip
            out.append(dataclasses.replace(sc, name=f"CCRb {gap:g} m -{decel:g} m/s^2",
                                           kind="ccr"))  # fmt: skip
    return out
