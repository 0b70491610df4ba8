"""``safeacc falsify --controller acc``: the ACC with a scripted driver per scenario
(safeacc.falsify.drivers), in the declared world."""

from __future__ import annotations

from safeacc.acc.controller import ACCController
from safeacc.acc.machine import State
from safeacc.core.config import Config
from safeacc.falsify import drivers, worlds
from safeacc.falsify.campaign import random_campaign
from safeacc.falsify.families import PARAMETRIC, Context, sample
from safeacc.sim.executors import make_executor
from safeacc.sim.simulation import simulate

CONFIG = Config()
CTX = Context(CONFIG, (), worlds.params(CONFIG))


def test_each_scenario_has_its_own_driver_the_same_every_time() -> None:
    scripts = [drivers.driver(3, i, 60.0) for i in range(40)]
    assert scripts == [drivers.driver(3, i, 60.0) for i in range(40)]
    assert len({s.actions for s in scripts}) > 30  # (two drivers may only engage)
    for s in scripts:
        assert [(a.time, a.kind) for a in s.actions[:2]] == [(0.0, "main_on"), (0.5, "set")]
        assert all(0.0 <= a.time <= 60.0 for a in s.actions)
    kinds = {a.kind for s in scripts for a in s.actions}
    assert kinds == {"main_on", "main_off", *drivers.KINDS}


def test_the_drivers_engage_override_and_cancel() -> None:
    """The scripted drivers reach every state of the machine (the falsifier drives the
    ACC through its transitions, not only cruising)."""
    seen: set[State] = set()
    for i in range(12):
        spec = sample(0, i, CTX, PARAMETRIC)
        scenario = spec.scenario()
        acc = ACCController(CONFIG, drivers.driver(0, i, scenario.duration))
        simulate(acc, scenario, CONFIG, worlds.world(spec, CONFIG))
        seen |= {r.state for r in acc.records}
    assert {State.STANDBY, State.OVERRIDE} <= seen
    assert seen & {State.SPEED, State.FOLLOW}


def test_a_campaign_of_the_acc_never_collides_inside_the_invariant() -> None:
    with make_executor("local", None, 2) as ex:
        camp = random_campaign(
            [drivers.CONTROLLER, "hybrid"], 40, 11, CTX, ex, PARAMETRIC, progress=False
        )
    assert camp.backends == {"acc": "batch", "hybrid": "batch"}
    records = camp.records["acc"]
    assert len(records) == 40 and {r["controller"] for r in records} == {"acc"}
    inside = [r for r in records if not r["outside_invariant"]]
    assert inside and not any(r["collided"] for r in inside)
    gaps = [r["min_gap"] for r in records]
    assert gaps != [r["min_gap"] for r in camp.records["hybrid"]]  # it drove, differently


def test_batched_acc_records_do_not_depend_on_the_workers() -> None:
    """The ACC's campaign on the batched backend: the same records on 1 and 2 workers."""
    runs = []
    for workers in (1, 2):
        with make_executor("local", workers=workers) as ex:
            camp = random_campaign(
                [drivers.CONTROLLER], 20, 8, CTX, ex, PARAMETRIC, progress=False, chunk=10
            )
        assert camp.backends == {"acc": "batch"}
        runs.append(camp.records)
    assert runs[0] == runs[1]
    assert runs[0]["acc"][19]["index"] == 19
