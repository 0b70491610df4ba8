"""The names the ``safeacc`` parser offers as choices, without importing their modules.

Building the parser (``safeacc --help``, ``safeacc COMMAND --help``) must not load the
simulator, the solvers, z3 or matplotlib, so the choices are spelled out here;
``tests/cli/test_parser.py`` checks each against the module that defines it.
"""

from __future__ import annotations

CONTROLLERS = (
    "mpc", "safe", "hybrid", "cth", "idm", "rss", "simplex-cth", "simplex-idm", "simplex-rss",
    "learned", "learned-hybrid",
)  # fmt: skip
"""``safeacc.sim.simulation.CONTROLLERS``."""
FALSIFIED = (*CONTROLLERS, "acc")
"""``safeacc.falsify.campaign.CONTROLLERS``: the ACC with a scripted driver too."""
FAMILIES = ("sinusoid", "piecewise", "stop_and_go", "cruise_brake", "cut_in", "drive_cycle")
"""``safeacc.falsify.families.FAMILIES``."""
BACKENDS = ("batch", "single")
"""``safeacc.falsify.batch.BACKENDS``."""
BATCHABLE = ("mpc", "safe", "hybrid", "learned", "learned-hybrid", "acc")
"""``safeacc.falsify.batch.BATCHABLE``."""
BATCH_CHUNK = 5000
"""``safeacc.falsify.batch.BATCH_CHUNK``."""
OBJECTIVES = ("min_gap", "min_ttc")
"""``safeacc.falsify.campaign.OBJECTIVES``."""
WORLDS = ("declared", "model")
"""``safeacc.falsify.worlds.WORLDS``."""
ADVANCED = ("mpc", "can", "learned")
"""``safeacc.monitor.options.ADVANCED``: the monitor's advanced controllers."""
EXECUTORS = ("local", "ray")
"""``safeacc.sim.executors.KINDS``."""
INITIAL_GAP = 10.0
"""[m], ``safeacc.sim.scenarios.INITIAL_GAP``."""
