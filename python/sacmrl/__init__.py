"""sacmrl from Python: the multi-vessel collision-avoidance simulator, its scenario
generators and the trained SACMRL policies.

- :mod:`sacmrl.env` — ``ShipEnv`` (a Gymnasium env for one own ship), ``ShipParallelEnv`` (a
  PettingZoo parallel env for several policy vessels) and ``ShipVectorEnv`` (a Gymnasium
  vector env over the Rust ``BatchEnv``).
- :mod:`sacmrl.policy` — ``load`` (a trained policy as a ``torch.nn.Module``), ``act`` and
  ``RustPolicy`` (the pure-Rust network, no torch needed), ``Agent`` (drives an env's policy
  vessels exactly as ``sacmrl simulate`` does).
- :mod:`sacmrl.eval` — the maps and metrics of ``sacmrl eval``.
- :mod:`sacmrl.bench` — ``python -m sacmrl.bench``: vector-env throughput.

Importing ``sacmrl`` registers the Gymnasium ids ``sacmrl/Crossing-v0``,
``sacmrl/WaterAreaA-v0``, ``sacmrl/HighRisk-v0`` and ``sacmrl/WaterAreaB-v0``
(``gymnasium.make("sacmrl/Crossing-v0")``, ``gymnasium.make_vec(..., vectorization_mode=
"vector_entry_point")``).
"""

from __future__ import annotations

import pkgutil

# `sacmrl` is also the top-level name of the gRPC stubs generated from proto/sacmrl/v1 (the
# external simulator example puts them on sys.path): let `sacmrl.v1` resolve from there.
__path__ = pkgutil.extend_path(__path__, __name__)

from . import _core  # noqa: E402
from ._registration import ENV_IDS, register_envs  # noqa: E402

__version__: str = _core.__version__

#: The rudder command of each action in degrees (negative = port).
RUDDER_ACTIONS_DEG: list[float] = list(_core.RUDDER_ACTIONS_DEG)
#: Number of discrete actions.
N_ACTIONS: int = _core.N_ACTIONS
#: The scenario generators (``generator=`` of the environments).
GENERATOR_NAMES: list[str] = list(_core.GENERATOR_NAMES)

register_envs()

__all__ = [
    "ENV_IDS",
    "GENERATOR_NAMES",
    "N_ACTIONS",
    "RUDDER_ACTIONS_DEG",
    "__version__",
    "register_envs",
]
