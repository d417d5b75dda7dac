"""ShipEnv: Gymnasium's checker, seeding, terminated vs truncated, info, render, presets."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sacmrl
from sacmrl.env import ShipEnv, feature_names


@pytest.mark.parametrize("env_id", sorted(sacmrl.ENV_IDS))
def test_every_registered_env_passes_gymnasiums_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert env.action_space == gym.spaces.Discrete(5)
    env.close()


def run(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    rows = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        rows.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(rows), np.array(rewards)


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    actions = np.random.default_rng(0).integers(0, 5, 400)
    a = run(gym.make("sacmrl/WaterAreaA-v0"), 7, actions)
    b = run(gym.make("sacmrl/WaterAreaA-v0"), 7, actions)
    c = run(gym.make("sacmrl/WaterAreaA-v0"), 8, actions)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert a[0].shape != c[0].shape or not np.array_equal(a[0], c[0])


def test_unseeded_resets_continue_the_seeded_stream():
    env = ShipEnv(generator="water-area-a")
    env.reset(seed=3)
    first = env.scenario_toml()
    env.reset()
    second = env.scenario_toml()
    env.reset(seed=3)
    assert env.scenario_toml() == first
    env.reset()
    assert env.scenario_toml() == second != first


def test_a_collision_terminates_and_the_step_limit_truncates(tmp_path):
    env = gym.make("sacmrl/Crossing-v0")
    # Rudder amidships on a collision course: the crossing target hits the own ship.
    env.reset(seed=3)
    while True:
        _, _, term, trunc, info = env.step(2)
        if term or trunc:
            break
    assert term and not trunc
    assert info["outcome"] == "vessel-collision"
    assert info["episode"]["success"] is False
    # The same map with a 60 s limit: time runs out first.
    text = env.unwrapped.scenario_toml()
    short = ShipEnv(scenario_toml=text.replace("[area]", "max_duration_s = 60.0\n\n[area]", 1))
    short.reset(seed=0)
    steps = 0
    while True:
        _, _, term, trunc, info = short.step(2)
        steps += 1
        if term or trunc:
            break
    assert trunc and not term
    assert info["outcome"] == "timeout"
    assert steps * short.sim.time_step_s == pytest.approx(60.0)


def test_info_reports_cpa_colregs_class_and_separation():
    env = gym.make("sacmrl/Crossing-v0")
    _, info = env.reset(seed=3)
    assert info["outcome"] is None
    assert info["colregs_class"] == ["crossing-give-way"]
    assert info["dcpa_m"].shape == (1,) and info["tcpa_s"][0] > 0
    d0 = info["encounters"][0]["distance_m"]
    assert info["min_separation_m"] == pytest.approx(d0)
    _, _, _, _, info = env.step(4)
    assert info["min_separation_m"] <= d0


def test_render_returns_the_path_diagram_as_rgb():
    env = gym.make("sacmrl/WaterAreaB-v0", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(20):
        env.step(2)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[1] == 800 and img.shape[0] > 100
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10


def test_reward_presets_differ_and_others_can_keep_course():
    actions = [2] * 30
    shaped = run(ShipEnv(generator="water-area-a", reward="shaped"), 1, actions)[1]
    paper = run(ShipEnv(generator="water-area-a", reward="paper"), 1, actions)[1]
    assert not np.allclose(shaped, paper)
    env = ShipEnv(generator="high-risk", others="keep-course")
    env.reset(seed=2)
    controllers = [v["controller"] for v in env.sim.vessels(0)]
    assert controllers.count("policy") == 1 and "keep-course" in controllers
    assert len(feature_names()) == env.observation_space.shape[0]


def test_bad_arguments_fail_with_a_message():
    with pytest.raises(ValueError, match="no z dimension"):
        ShipEnv(generator="water-area-a", fixed_z={"nope": 0.5})
    with pytest.raises(ValueError, match="unknown"):
        ShipEnv(generator="no-such-generator")
    env = ShipEnv(generator="water-area-a")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not in 0..5"):
        env.step(7)
