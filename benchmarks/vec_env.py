"""Environment steps per second: ``python -m benchmarks.vec_env [--quick] [--json OUT]``.

Run from the repository root (``make bench``).  In one process, one after the other, the
same task (``safeacc/CarFollowing-v0``: mixed leads, worlds drawn at random inside the
declared bounds, ``--switch`` with the proved Switch in the loop, the default both), the
actions uniform in the action space from a fixed seed, episodes restarted as they end:

1. **Baseline**: the single environment :class:`safeacc.learn.env.CarFollowingEnv` (the
   one-by-one closed loop), ``--single-steps`` steps (default 20,000), reset by hand at
   each episode's end;
2. **Vector**: :class:`safeacc.learn.vec_env.CarFollowingVecEnv` with each ``num_envs`` of
   ``--sizes`` (default 64 and 256), ``--vec-steps`` environment steps in all (default
   200,000: steps x num_envs), autoreset by the environment (a reset step counts as an
   environment step, as it does for gymnasium's vector environments).

Per measurement: environment steps per second of wall time and per CPU second
(:func:`time.process_time`, which other jobs on the shared machine disturb much less),
the load average (``/proc/loadavg``'s 1-minute figure) before and after, and the ratio
vector / single for both.  The fastest of ``--repeats`` (default 1) runs counts.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from safeacc.core.config import Config
from safeacc.learn.env import CarFollowingEnv
from safeacc.learn.vec_env import CarFollowingVecEnv

SEED = 0


def _timed(run: Any) -> dict[str, float]:
    load0 = os.getloadavg()[0]
    start, cpu = time.perf_counter(), time.process_time()
    steps = run()
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return {
        "steps": steps,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps_per_s": steps / wall,
        "steps_per_cpu_s": steps / cpu,
        "loadavg_start": load0,
        "loadavg_end": os.getloadavg()[0],
    }


def single(config: Config, switch: bool, steps: int) -> Any:
    """A run of ``steps`` steps of the single environment (reset by hand), built and reset
    before the timing starts."""
    env = CarFollowingEnv(config, lead="mixed", world="random", switch=switch)
    env.reset(seed=SEED)
    rng = np.random.default_rng(SEED)
    m = config.mpc
    actions = rng.uniform(m.min_accel, m.max_accel, (steps, 1)).astype(np.float32)

    def run() -> int:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        return steps

    return run


def vector(config: Config, switch: bool, num_envs: int, env_steps: int) -> Any:
    """A run of ``env_steps`` environment steps (steps x num_envs) of the vector
    environment, built and reset before the timing starts."""
    env = CarFollowingVecEnv(num_envs, config, lead="mixed", world="random", switch=switch)
    env.reset(seed=SEED)
    rng = np.random.default_rng(SEED)
    m = config.mpc
    steps = max(env_steps // num_envs, 1)
    actions = rng.uniform(m.min_accel, m.max_accel, (steps, num_envs, 1)).astype(np.float32)

    def run() -> int:
        for a in actions:
            env.step(a)
        return steps * num_envs

    return run


def measure(args: argparse.Namespace) -> dict[str, Any]:
    config = Config()
    out: dict[str, Any] = {"meta": {"loadavg_start": list(os.getloadavg()),
                                    "cpus": os.cpu_count()}, "runs": []}  # fmt: skip
    single(config, False, 200)()  # warm-up: imports, the shipped policy, first calls
    vector(config, False, 8, 200)()
    for switch in args.switch:
        base = min(
            (_timed(single(config, switch, args.single_steps)) for _ in range(args.repeats)),
            key=lambda r: r["wall_s"],
        )
        out["runs"].append({"env": "single", "num_envs": 1, "switch": switch, **base})
        for n in args.sizes:
            best = min(
                (_timed(vector(config, switch, n, args.vec_steps))
                 for _ in range(args.repeats)),
                key=lambda r: r["wall_s"],
            )  # fmt: skip
            best["ratio_wall"] = best["steps_per_s"] / base["steps_per_s"]
            best["ratio_cpu"] = best["steps_per_cpu_s"] / base["steps_per_cpu_s"]
            out["runs"].append({"env": "vector", "num_envs": n, "switch": switch, **best})
    out["meta"]["loadavg_end"] = list(os.getloadavg())
    return out


def report(result: dict[str, Any]) -> str:
    lines = [
        f"{'env':<8}{'num_envs':>9}{'switch':>8}{'steps':>9}{'wall s':>8}{'cpu s':>8}"
        f"{'steps/s':>10}{'steps/cpu-s':>12}{'x wall':>8}{'x cpu':>8}{'load':>12}"
    ]
    for r in result["runs"]:
        ratio = (f"{r['ratio_wall']:>8.1f}{r['ratio_cpu']:>8.1f}" if "ratio_wall" in r
                 else f"{'1.0':>8}{'1.0':>8}")  # fmt: skip
        lines.append(
            f"{r['env']:<8}{r['num_envs']:>9}{r['switch']!s:>8}{r['steps']:>9}"
            f"{r['wall_s']:>8.2f}{r['cpu_s']:>8.2f}{r['steps_per_s']:>10.0f}"
            f"{r['steps_per_cpu_s']:>12.0f}{ratio}"
            f"{r['loadavg_start']:>6.2f}-{r['loadavg_end']:.2f}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of the steps")
    parser.add_argument("--single-steps", type=int, default=20_000)
    parser.add_argument("--vec-steps", type=int, default=200_000)
    parser.add_argument("--sizes", type=lambda s: [int(x) for x in s.split(",")],
                        default=[64, 256])  # fmt: skip
    parser.add_argument("--switch", type=lambda s: [x == "on" for x in s.split(",")],
                        default=[False, True], help="off,on (default both)")  # fmt: skip
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if args.quick:
        args.single_steps, args.vec_steps = args.single_steps // 10, args.vec_steps // 10
    result = measure(args)
    print(report(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
