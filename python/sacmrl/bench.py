"""``python -m sacmrl.bench``: ShipVectorEnv throughput from Python on one core.

Steps a :class:`~sacmrl.env.ShipVectorEnv` with pre-drawn random actions (the RNG is not part
of the measurement, as in ``sacmrl bench sim``) and reports vessel-steps per second: every
vessel of every environment, own ship and scripted ones, counts once per step. Workloads:
``crossing`` (``sacmrl/Crossing-v0``: own ship + one target) and ``ring`` (the three-vessel
ring of ``sacmrl bench sim``, own ship + two vessels keeping their course). Prints one JSON
line per workload with ``--json``.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time

import numpy as np

from . import _core
from .env import ShipVectorEnv


def ring_scenario(n: int = 3, radius_m: float = 3000.0) -> str:
    """The ring of ``sacmrl bench sim`` (vessels on a circle, bound for the opposite point,
    two small obstacles) with vessel 0 as the own ship and the others keeping course."""
    lines = [
        f'name = "ring-{n}"',
        'description = "benchmark: vessels on a ring crossing at the centre"',
        "",
        "[area]",
        f"x_min_m = {-1.3 * radius_m}",
        f"x_max_m = {1.3 * radius_m}",
        f"y_min_m = {-1.3 * radius_m}",
        f"y_max_m = {1.3 * radius_m}",
        "",
    ]
    for x, y, r in ((0.45, 0.1, 0.06), (-0.35, 0.4, 0.05)):
        lines += [
            "[[obstacles]]",
            f"x_m = {x * radius_m}",
            f"y_m = {y * radius_m}",
            f"radius_m = {r * radius_m}",
            "",
        ]
    for k in range(n):
        a = 2 * math.pi * k / n
        s, c = math.sin(a), math.cos(a)
        lines += [
            "[[vessels]]",
            f'name = "V{k}"',
            'type = "coastal"',
            f'controller = "{"policy" if k == 0 else "keep-course"}"',
            f"x_m = {radius_m * s}",
            f"y_m = {radius_m * c}",
            f"heading_deg = {(math.degrees(a) + 180.0) % 360.0}",
            f"goal_x_m = {-radius_m * s}",
            f"goal_y_m = {-radius_m * c}",
            "goal_radius_m = 150.0",
            "",
        ]
    return "\n".join(lines)


def bench(env: ShipVectorEnv, seconds: float, repeats: int) -> dict:
    env.reset(seed=7)
    rng = np.random.default_rng(7)
    table = rng.integers(0, _core.N_ACTIONS, size=(1024, env.num_envs)).astype(np.int64)
    for i in range(200):
        env.step(table[i % 1024])
    vessels = int(env.vessels_per_env().sum())
    rates = []
    cursor = 0
    for _ in range(max(repeats, 1)):
        steps = 0
        start = time.perf_counter()
        while time.perf_counter() - start < seconds / max(repeats, 1):
            for _ in range(50):
                env.step(table[cursor])
                cursor = (cursor + 1) % 1024
            steps += 50
        rates.append(steps * vessels / (time.perf_counter() - start))
    median = statistics.median(rates)
    return {
        "vessel_steps_per_sec": median,
        "runs_vessel_steps_per_sec": rates,
        "env_steps_per_sec": median / vessels * env.num_envs,
        "ns_per_vessel_step": 1e9 / median,
        "envs": env.num_envs,
        "vessels": vessels,
        "obs_dim": env.single_observation_space.shape[0],
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m sacmrl.bench", description=__doc__.split("\n")[0])
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--workload", choices=["crossing", "ring", "both"], default="both")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    workloads = ["crossing", "ring"] if args.workload == "both" else [args.workload]
    for w in workloads:
        if w == "crossing":
            env = ShipVectorEnv(args.envs, config_toml=_core.TRAIN_CONFIG_TOML)
        else:
            env = ShipVectorEnv(args.envs, scenario_toml=ring_scenario(), others="keep-course")
        r = {"workload": w, **bench(env, args.seconds, args.repeats)}
        if args.json:
            print(json.dumps(r))
        else:
            print(
                f"{w}: {r['vessel_steps_per_sec'] / 1e6:.2f} M vessel-steps/s median of "
                f"{args.repeats} runs ({r['ns_per_vessel_step']:.1f} ns per vessel-step; "
                f"{r['envs']} envs, {r['vessels']} vessels, obs_dim {r['obs_dim']})"
            )


if __name__ == "__main__":
    main()
