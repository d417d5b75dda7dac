"""ShipParallelEnv: PettingZoo's API test, agents by vessel name."""

from __future__ import annotations

import pytest

pettingzoo = pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test  # noqa: E402

from sacmrl.env import ShipParallelEnv  # noqa: E402


def test_water_area_b_passes_the_parallel_api_test(repo):
    env = ShipParallelEnv(repo / "configs/scenarios/water-area-b.toml")
    assert env.possible_agents == ["R", "G", "W"]
    parallel_api_test(env, num_cycles=400)


def test_generated_maps_pass_the_parallel_api_test():
    parallel_api_test(ShipParallelEnv(generator="high-risk"), num_cycles=200)


def test_agents_leave_when_done_and_report_their_outcome(repo):
    env = ShipParallelEnv(repo / "configs/scenarios/water-area-b.toml")
    env.reset(seed=0)
    outcomes = {}
    while env.agents:
        _, _, terms, truncs, infos = env.step({a: 2 for a in env.agents})
        for a in terms:
            if terms[a] or truncs[a]:
                outcomes[a] = infos[a]["outcome"]
    assert set(outcomes) == {"R", "G", "W"}
    assert all(o is not None for o in outcomes.values())
