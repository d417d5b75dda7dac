"""The Gymnasium ids of sacmrl's tasks."""

from __future__ import annotations

import gymnasium

from . import _core

#: id -> keyword arguments of ``ShipEnv`` / ``ShipVectorEnv``.
ENV_IDS: dict[str, dict] = {
    # The task of the embedded default training config (configs/train.toml): Water Area A,
    # the own ship and one target crossing from starboard on a collision course, open water.
    "sacmrl/Crossing-v0": {"config_toml": _core.TRAIN_CONFIG_TOML},
    # Water Area A with every z dimension drawn uniformly (1-3 targets, obstacles, ...).
    "sacmrl/WaterAreaA-v0": {"generator": "water-area-a"},
    # The high-risk narrow passage; the own ship is the first policy vessel, the other
    # vessels are goal-seeking.
    "sacmrl/HighRisk-v0": {"generator": "high-risk"},
    # The paper's fixed Water Area B map (configs/scenarios/water-area-b.toml); own ship R.
    "sacmrl/WaterAreaB-v0": {
        "scenario_toml": _core.WATER_AREA_B_TOML,
        "scenario_name": "water-area-b",
    },
}


def register_envs() -> None:
    """Registers every id of :data:`ENV_IDS` (done on ``import sacmrl``; idempotent)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="sacmrl.env:ShipEnv",
            vector_entry_point="sacmrl.env:ShipVectorEnv",
            kwargs=dict(kwargs),
        )
