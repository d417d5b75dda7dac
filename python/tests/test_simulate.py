"""Same seed, same trajectory as `sacmrl simulate`; same maps and figures as `sacmrl eval`."""

from __future__ import annotations

import csv
import json
import subprocess

import numpy as np
import pytest

import sacmrl
from sacmrl.env import ShipEnv, ShipParallelEnv
from sacmrl.eval import eval_maps, evaluate, evaluate_checkpoint
from sacmrl.policy import Agent, RustPolicy


def simulate(sacmrl_bin, out, *args):
    subprocess.run([sacmrl_bin, "simulate", *args, "--out", out], check=True, capture_output=True)
    with open(out / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    return rows, json.loads((out / "summary.json").read_text())


def compare(rows, traj, names):
    assert len(rows) == len(traj)
    for row, t in zip(rows, traj):
        assert int(row["step"]) == int(t[0])
        assert row["vessel"] == names[int(t[2])]
        for k, col in (("x_m", 3), ("y_m", 4), ("heading_deg", 5), ("return", 10)):
            assert float(row[k]) == pytest.approx(t[col], abs=1e-3), (row, k)


def test_water_area_b_with_the_shipped_policy_is_the_simulate_trajectory(repo, sacmrl_bin, tmp_path):
    scenario = repo / "configs/scenarios/water-area-b.toml"
    ck = repo / "policies/sacmrl"
    rows, summary = simulate(
        sacmrl_bin, tmp_path / "sim", "--scenario", scenario, "--checkpoint", ck, "--seed", "5"
    )
    env = ShipParallelEnv(scenario, config=ck, record=True)
    agent = Agent(RustPolicy(ck), seed=5)
    env.reset(seed=0)
    while env.agents:
        a = env.sim.agent_actions(agent)
        env.step({x: a[i] for i, x in enumerate(env.possible_agents) if x in env.agents})
    compare(rows, env.sim.trajectory(), env.possible_agents)
    outcomes = {v["name"]: v["outcome"] for v in summary["vessels"]}
    assert outcomes == {v["name"]: v["status"] for v in env.sim.vessels(0)}


def test_a_crossing_map_in_shipenv_is_the_simulate_trajectory(repo, sacmrl_bin, tmp_path):
    env = ShipEnv(config_toml=sacmrl._core.TRAIN_CONFIG_TOML)
    env.reset(seed=11)
    scenario = tmp_path / "crossing.toml"
    scenario.write_text(env.scenario_toml())
    ck = repo / "policies/default"
    rows, _ = simulate(
        sacmrl_bin, tmp_path / "sim", "--scenario", scenario, "--checkpoint", ck, "--seed", "9"
    )
    env = ShipEnv(scenario, config=ck, record=True)
    agent = Agent(RustPolicy(ck), seed=9)
    env.reset(seed=0)
    while True:
        a = env.sim.agent_actions(agent)[env.sim.own_index(0)]
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            break
    names = [v["name"] for v in env.sim.vessels(0)]
    compare(rows, env.sim.trajectory(), names)


CROSSING_Z = {"vessels": 0.0, "encounter_course_deg": 0.25, "dcpa_m": 0.5, "obstacles": 0.0}


def test_eval_maps_and_figures_are_sacmrl_evals(repo, sacmrl_bin):
    fixed = ",".join(f"{k}={v}" for k, v in CROSSING_Z.items())
    out = subprocess.run(
        [sacmrl_bin, "eval", "--checkpoint", repo / "policies/default", "--generator",
         "water-area-a", "--fixed-z", fixed, "--maps", "6", "--seed", "17", "--json"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    expected = json.loads(out[out.index("{"):])
    maps = eval_maps("water-area-a", 6, 17, CROSSING_Z)
    got, _ = evaluate_checkpoint(repo / "policies/default", maps, 17)
    for key in ("maps", "agent_vessels", "success_rate", "goal_rate", "vessel_collisions",
                "obstacle_collisions", "out_of_area", "timeouts", "maps_with_collision"):
        assert got[key] == expected[key], key
    for key in ("mean_return", "min_separation_m", "mean_min_separation_m"):
        assert got[key] == pytest.approx(expected[key], rel=1e-9), key


def test_evaluate_runs_a_python_controller_on_the_maps():
    maps = eval_maps("water-area-a", 3, 1, CROSSING_Z)
    report, summaries = evaluate(lambda obs: 2, maps, controller="amidships")
    assert report["maps"] == 3 and len(summaries) == 3
    assert report["controller"] == "amidships"
    assert 0.0 <= report["success_rate"] <= 1.0
