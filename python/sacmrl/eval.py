"""The maps and the metrics of ``sacmrl eval``, for any controller written in Python.

``eval_maps(generator, n, seed, fixed_z)`` gives exactly the maps ``sacmrl eval --generator
... --maps n --seed s --fixed-z ...`` runs; :func:`evaluate` runs a Python ``predict``
function (one own ship per map, as in :class:`~sacmrl.env.ShipEnv`) on them and
:func:`report` computes the figures of ``eval.json`` (``success_rate``, ``goal_rate``,
``vessel_collisions``, ``obstacle_collisions``, ``out_of_area``, ``timeouts``,
``maps_with_collision``, ``mean_return``, ``min_separation_m``, ``mean_min_separation_m``)
from the episode summaries, with the same definitions. :func:`evaluate_checkpoint` runs a
trained sacmrl policy through the pure-Rust inference as ``sacmrl eval --checkpoint`` does.
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, Optional, Sequence, Union

import numpy as np

from . import _core
from .env import ShipEnv, ShipParallelEnv, _read

PathLike = Union[str, "os.PathLike[str]"]

_COLLISIONS = ("vessel-collision", "obstacle-collision", "out-of-area")


def eval_maps(
    generator: str,
    n: int,
    seed: int,
    fixed_z: Optional[dict] = None,
    env_config: Optional[PathLike] = None,
) -> list[str]:
    """The ``n`` maps of ``sacmrl eval --generator G --maps n --seed s`` as scenario TOML
    texts (the free z dimensions drawn from one ChaCha8 RNG seeded with ``seed``, map k with
    scenario seed ``seed + k``)."""
    return _core.eval_maps(
        generator,
        n,
        seed,
        None if fixed_z is None else {k: float(v) for k, v in fixed_z.items()},
        _read(env_config),
    )


def report(summaries: Sequence[dict], controller: str = "python") -> dict:
    """``eval.json``'s figures from episode summaries (``info["episode"]`` of the envs):
    counts over policy vessels, rates over maps, as ``sacmrl eval`` computes them."""
    r: dict[str, Any] = {
        "controller": controller,
        "maps": len(summaries),
        "agent_vessels": 0,
        "success_rate": 0.0,
        "goal_rate": 0.0,
        "vessel_collisions": 0,
        "obstacle_collisions": 0,
        "out_of_area": 0,
        "timeouts": 0,
        "maps_with_collision": 0,
        "mean_return": 0.0,
        "min_separation_m": math.inf,
        "mean_min_separation_m": 0.0,
    }
    successes = goals = 0
    ret_sum = 0.0
    key = {
        "vessel-collision": "vessel_collisions",
        "obstacle-collision": "obstacle_collisions",
        "out-of-area": "out_of_area",
        "timeout": "timeouts",
    }
    for s in summaries:
        agents = [v for v in s["vessels"] if v["is_agent"]]
        if all(v["outcome"] == "goal" for v in agents):
            successes += 1
        map_min = math.inf
        collided = False
        for v in agents:
            r["agent_vessels"] += 1
            ret_sum += v["episode_return"]
            map_min = min(map_min, v["min_separation_m"])
            if v["outcome"] == "goal":
                goals += 1
            else:
                r[key[v["outcome"]]] += 1
            collided |= v["outcome"] in _COLLISIONS
        if collided:
            r["maps_with_collision"] += 1
        if math.isfinite(map_min):
            r["min_separation_m"] = min(r["min_separation_m"], map_min)
            r["mean_min_separation_m"] += map_min
    n = max(len(summaries), 1)
    r["success_rate"] = successes / n
    r["goal_rate"] = goals / max(r["agent_vessels"], 1)
    r["mean_return"] = ret_sum / max(r["agent_vessels"], 1)
    r["mean_min_separation_m"] /= n
    return r


def evaluate(
    predict: Callable[[np.ndarray], Any],
    maps: Sequence[str],
    *,
    env_config: Optional[PathLike] = None,
    config: Optional[PathLike] = None,
    config_toml: Optional[str] = None,
    reset: Optional[Callable[[], None]] = None,
    controller: str = "python",
    others: str = "goal-seeking",
) -> tuple[dict, list[dict]]:
    """Runs ``predict(obs) -> action`` as the own ship of every map (scenario TOML texts,
    e.g. from :func:`eval_maps`); ``reset()`` is called before each map (for recurrent
    controllers). ``env_config``, ``config`` or ``config_toml`` give the env config as for
    the envs. Returns ``(report, summaries)``. Maps with one policy vessel (every
    ``water-area-a`` map without a policy share, the crossing task) run exactly as in
    ``sacmrl eval``; on maps with more, the others are steered by ``others``."""
    summaries = []
    for k, text in enumerate(maps):
        env = ShipEnv(
            scenario_toml=text,
            scenario_name=f"map-{k}",
            env_config=env_config,
            config=config,
            config_toml=config_toml,
            others=others,
        )
        obs, _ = env.reset(seed=k)
        if reset is not None:
            reset()
        while True:
            obs, _, term, trunc, info = env.step(predict(obs))
            if term or trunc:
                summaries.append(info["episode"])
                break
    return report(summaries, controller), summaries


def evaluate_checkpoint(
    checkpoint: PathLike,
    maps: Sequence[str],
    seed: int,
    *,
    greedy: bool = False,
) -> tuple[dict, list[dict]]:
    """A trained sacmrl policy on ``maps`` with the pure-Rust inference, every policy vessel
    driven by it, map k drawn with seed ``seed + k``: the figures of ``sacmrl eval
    --checkpoint``."""
    from .policy import Agent, RustPolicy

    policy = RustPolicy(os.fspath(checkpoint))
    config = policy.config_path
    summaries = []
    for k, text in enumerate(maps):
        env = ShipParallelEnv(scenario_toml=text, scenario_name=f"map-{k}", config=config)
        agent = Agent(policy, seed=(seed + k) % (2**64), greedy=greedy)
        env.reset(seed=0)
        while env.agents:
            actions = env.sim.agent_actions(agent)
            _, _, _, _, infos = env.step({a: actions[env._slot[a]] for a in env.agents})
            episode = next((i["episode"] for i in infos.values() if "episode" in i), None)
            if episode is not None:
                summaries.append(episode)
    name = "policy (greedy)" if greedy else "policy"
    return report(summaries, name), summaries
