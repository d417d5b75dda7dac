"""ShipVectorEnv: the same episodes as ShipEnv, Gymnasium 1.x autoreset in both modes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import sacmrl
from sacmrl.env import ShipEnv, ShipVectorEnv

N = 4


def reference_envs(seed):
    envs = [ShipEnv(generator="water-area-a") for _ in range(N)]
    obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    return envs, np.array(obs)


def test_next_step_autoreset_matches_single_envs_step_for_step():
    vec = ShipVectorEnv(N, generator="water-area-a")
    obs, _ = vec.reset(seed=10)
    envs, ref_obs = reference_envs(10)
    assert np.array_equal(obs, ref_obs)
    rng = np.random.default_rng(1)
    pending = [False] * N
    episodes = 0
    for _ in range(600):
        a = rng.integers(0, 5, N)
        obs, rew, term, trunc, info = vec.step(a)
        for i, env in enumerate(envs):
            if pending[i]:
                # Gymnasium's next-step rule: this step resets, ignores the action.
                o, _ = env.reset()
                assert np.array_equal(obs[i], o)
                assert rew[i] == 0 and not term[i] and not trunc[i]
                pending[i] = False
                continue
            o, r, te, tr, inf = env.step(a[i])
            assert np.array_equal(obs[i], o)
            assert rew[i] == np.float32(r) and term[i] == te and trunc[i] == tr
            if te or tr:
                pending[i] = True
                episodes += 1
                assert info["_outcome"][i] and info["outcome"][i] == inf["outcome"]
                assert info["success"][i] == inf["episode"]["success"]
    assert episodes >= N


def test_same_step_autoreset_returns_the_final_observation_in_info():
    vec = ShipVectorEnv(N, generator="water-area-a", autoreset_mode=AutoresetMode.SAME_STEP)
    vec.reset(seed=20)
    envs, _ = reference_envs(20)
    rng = np.random.default_rng(2)
    finals = 0
    for _ in range(600):
        a = rng.integers(0, 5, N)
        obs, rew, term, trunc, info = vec.step(a)
        for i, env in enumerate(envs):
            o, r, te, tr, _ = env.step(a[i])
            assert rew[i] == np.float32(r) and term[i] == te and trunc[i] == tr
            if te or tr:
                finals += 1
                assert info["_final_obs"][i]
                assert np.array_equal(info["final_obs"][i], o)
                o, _ = env.reset()
            assert np.array_equal(obs[i], o)
    assert finals >= N


def test_make_vec_and_seed_lists():
    vec = gym.make_vec("sacmrl/Crossing-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(vec.unwrapped, ShipVectorEnv)
    assert vec.observation_space.shape == (3, vec.single_observation_space.shape[0])
    a, _ = vec.reset(seed=5)
    b, _ = vec.reset(seed=[5, 6, 7])
    assert np.array_equal(a, b)
    obs, *_ = vec.step(vec.action_space.sample())
    assert obs.dtype == np.float32 and vec.observation_space.contains(obs)
    with pytest.raises(ValueError):
        vec.step(np.full(3, 9))


def test_crossing_task_is_the_training_configs():
    vec = ShipVectorEnv(8, config_toml=sacmrl._core.TRAIN_CONFIG_TOML)
    vec.reset(seed=0)
    assert all(vec.sim.n_vessels(e) == 2 for e in range(8))
    # dcpa_m = 0.5 and the crossing course are held; the free dimensions vary.
    zs = np.array([vec.sim.z(e) for e in range(8)])
    assert np.ptp(zs, axis=0).max() > 0
