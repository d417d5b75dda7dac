"""Smoke runs of what the package ships besides the environments: the SB3 example (a few
thousand steps, a few maps) and the bench script."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def test_the_sb3_example_trains_and_evaluates(repo, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = subprocess.run(
        [sys.executable, repo / "examples/sb3/train_ppo.py", "--timesteps", "4096",
         "--n-envs", "16", "--eval-maps", "3", "--out", tmp_path / "run",
         "--compare", repo / "policies/default"],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    ).stdout.splitlines()
    report = json.loads(out[0])
    assert report["maps"] == 3 and 0.0 <= report["success_rate"] <= 1.0
    assert json.loads((tmp_path / "run/eval.json").read_text())["timesteps"] == 4096
    assert (tmp_path / "run/model.zip").exists()
    compare = json.loads(out[1])
    assert compare["maps"] == 3 and compare["controller"] == "policy"


def test_the_bench_script_reports_vessel_steps_per_second():
    out = subprocess.run(
        [sys.executable, "-m", "sacmrl.bench", "--envs", "8", "--seconds", "0.3",
         "--repeats", "1", "--json"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.splitlines()
    rows = [json.loads(line) for line in out]
    assert [r["workload"] for r in rows] == ["crossing", "ring"]
    assert rows[0]["vessels"] == 16 and rows[1]["vessels"] == 24
    assert all(r["vessel_steps_per_sec"] > 0 for r in rows)
