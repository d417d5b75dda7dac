"""Stable-Baselines3 PPO on ``sacmrl/Crossing-v0``, evaluated with ``sacmrl eval``'s metrics.

The script a researcher copies to compare an algorithm of theirs with SACMRL on the same
maps:

1. trains PPO on the crossing task of ``configs/train.toml`` (the own ship and one target
   crossing from starboard on a collision course) with :class:`sacmrl.env.ShipVectorEnv`
   (64 episodes stepped together in Rust), seen by SB3 through the small ``VecEnv`` adapter
   below (SB3 has its own vector API: same-step reset, ``terminal_observation``);
2. evaluates the trained model on the maps ``sacmrl train`` evaluates on (``[eval]`` of the
   config: 100 maps, seed 1000000) with the definitions of ``sacmrl eval`` (success rate,
   collisions, mean return, minimum separation), and writes ``eval.json`` beside
   ``model.zip``;
3. prints the same evaluation of the shipped SACMRL policy (``policies/default``) on the
   same maps for comparison.

    python examples/sb3/train_ppo.py --out runs/sb3-ppo               # full run
    python examples/sb3/train_ppo.py --timesteps 4096 --eval-maps 5   # a smoke run
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

import sacmrl
from sacmrl.env import ShipVectorEnv
from sacmrl.eval import eval_maps, evaluate, evaluate_checkpoint

REPO = Path(__file__).resolve().parents[2]


class Sb3ShipVecEnv(VecEnv):
    """SB3's ``VecEnv`` over a :class:`ShipVectorEnv` in same-step autoreset mode."""

    def __init__(self, env: ShipVectorEnv, seed: int = 0) -> None:
        self.env = env
        self._seed = seed
        self._actions = np.zeros(env.num_envs, dtype=np.int64)
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self._seed)
        self._seed += self.num_envs
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions[:] = actions

    def step_wait(self):
        obs, rew, term, trunc, info = self.env.step(self._actions)
        infos = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(term | trunc):
            infos[i] = {
                "terminal_observation": info["final_obs"][i],
                "TimeLimit.truncated": bool(trunc[i] and not term[i]),
                "is_success": bool(info["success"][i]),
                "episode": {"r": float(info["episode_return"][i]),
                            "l": int(info["episode_steps"][i])},
            }
        return obs, rew.astype(np.float32), term | trunc, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.env, attr_name)] * len(self._indices(indices))

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        return [getattr(self.env, method_name)(*args, **kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else indices


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--timesteps", type=int, default=1_500_000)
    p.add_argument("--n-envs", type=int, default=64)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--eval-maps", type=int, default=None, help="default: the config's [eval] maps")
    p.add_argument("--out", type=Path, default=Path("runs/sb3-ppo"))
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one core)")
    p.add_argument("--compare", default=str(REPO / "policies/default"),
                   help="a sacmrl checkpoint evaluated on the same maps ('' for none)")
    args = p.parse_args()
    import torch

    torch.set_num_threads(args.threads)

    config = tomllib.loads(sacmrl._core.TRAIN_CONFIG_TOML)
    fixed_z = config["task"]["fixed_z"]
    eval_seed = config["eval"]["seed"]
    n_maps = args.eval_maps or config["eval"]["maps"]

    env = ShipVectorEnv(
        args.n_envs,
        config_toml=sacmrl._core.TRAIN_CONFIG_TOML,
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    venv = Sb3ShipVecEnv(env, seed=args.seed)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=128,
        batch_size=2048,
        n_epochs=4,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        ent_coef=0.01,
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    train_s = time.perf_counter() - start
    args.out.mkdir(parents=True, exist_ok=True)
    model.save(args.out / "model.zip")

    maps = eval_maps(config["task"]["generator"], n_maps, eval_seed, fixed_z)
    report, _ = evaluate(
        lambda obs: int(model.predict(obs, deterministic=True)[0]),
        maps,
        config_toml=sacmrl._core.TRAIN_CONFIG_TOML,
        controller="sb3-ppo (greedy)",
    )
    report["train_seconds"] = train_s
    report["timesteps"] = args.timesteps
    (args.out / "eval.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report))
    if args.compare:
        sac, _ = evaluate_checkpoint(args.compare, maps, eval_seed)
        print(json.dumps({"compare": args.compare, **sac}))


if __name__ == "__main__":
    main()
