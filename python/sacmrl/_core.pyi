"""Type stubs of ``sacmrl._core``, the native module (PyO3) behind :mod:`sacmrl.env`,
:mod:`sacmrl.policy` and :mod:`sacmrl.eval`."""

from os import PathLike
from typing import Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

__version__: str
N_ACTIONS: int
RUDDER_ACTIONS_DEG: list[float]
GENERATOR_NAMES: list[str]
#: The text of configs/train.toml (the crossing task of ``sacmrl/Crossing-v0``).
TRAIN_CONFIG_TOML: str
#: The text of configs/scenarios/water-area-b.toml.
WATER_AREA_B_TOML: str

class Sim:
    """A batch of ``n_envs`` episodes of one scenario source (a Rust ``BatchEnv``)."""

    def __init__(
        self,
        n_envs: int,
        *,
        scenario_toml: Optional[str] = None,
        scenario_name: Optional[str] = None,
        generator: Optional[str] = None,
        fixed_z: Optional[dict[str, float]] = None,
        z: Optional[Sequence[float]] = None,
        config_path: Optional[str] = None,
        config_toml: Optional[str] = None,
        env_toml: Optional[str] = None,
        reward: Optional[str] = None,
        single_agent: bool = True,
        others: str = "goal-seeking",
        record: bool = False,
        seed: int = 0,
    ) -> None: ...
    @property
    def n_envs(self) -> int: ...
    @property
    def max_vessels(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def time_step_s(self) -> float: ...
    @property
    def env_json(self) -> str:
        """The env config in force, as JSON."""
    def reset(self, seed: Optional[int] = None, envs: Optional[list[int]] = None) -> None:
        """New episodes in every env or in ``envs``; with ``seed``, env e is seeded with
        ``seed + e`` first."""
    def step(
        self,
        actions: npt.NDArray[np.int64],
        obs: npt.NDArray[np.float32],
        reward: npt.NDArray[np.float32],
        terminated: npt.NDArray[np.bool_],
        truncated: npt.NDArray[np.bool_],
        autoreset: int,
    ) -> int:
        """Single-agent step of every env, writing into the given arrays; returns the number
        of episodes that ended. ``autoreset``: 0 none, 1 next step, 2 same step."""
    def own_obs(self) -> npt.NDArray[np.float32]:
        """The own ships' observations ``[n_envs, obs_dim]``."""
    def final_obs(self) -> npt.NDArray[np.float32]:
        """Same-step autoreset: the last observations of the envs that just ended."""
    def step_slots(self, actions: npt.NDArray[np.int64]) -> int:
        """Per-slot step (one action per slot ``[n_envs * max_vessels]``), no autoreset."""
    def slot_outputs(
        self,
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
    ]:
        """``(obs [n, V, obs_dim], reward [n, V], vessel_done [n, V], truncated [n, V],
        agent_active [n, V], episode_done [n])``."""
    def finished_json(self) -> str:
        """Summaries of the episodes that ended on the last step (JSON list)."""
    def own_index(self, e: int) -> int: ...
    def n_vessels(self, e: int) -> int: ...
    def step_count(self, e: int) -> int: ...
    def episode_over(self, e: int) -> bool: ...
    def scenario_toml(self, e: int) -> str: ...
    def scenario_name(self, e: int) -> str: ...
    def z(self, e: int) -> list[float]: ...
    def vessels(self, e: int) -> list[dict]:
        """Name, controller, is_agent, x_m, y_m, heading_deg, speed_mps, rudder_deg,
        yaw_rate_deg_per_s, status, last_reward, episode_return, min_separation_m."""
    def encounters(self, e: int, v: int) -> list[dict]:
        """Per other vessel: name, distance_m, dcpa_m, tcpa_s, colregs_class."""
    def comm_mask(self, e: int, range_m: float) -> npt.NDArray[np.float32]: ...
    def trajectory(self) -> npt.NDArray[np.float64]:
        """Env 0's frames as trajectory.csv's numeric columns (needs ``record=True``)."""
    def render_rgb(
        self, width_px: int = 800, title: Optional[str] = None
    ) -> npt.NDArray[np.uint8]:
        """Env 0's path diagram ``[height, width, 3]`` (needs ``record=True``)."""
    def agent_actions(self, agent: Agent) -> npt.NDArray[np.int64]:
        """The actions ``agent`` chooses for env 0's slots ``[max_vessels]``."""

class RustPolicy:
    """A trained policy run by the pure-Rust network."""

    def __init__(self, checkpoint: Union[str, PathLike[str]]) -> None: ...
    def model_config(self) -> dict[str, int]: ...
    @property
    def policy_version(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def gru_hidden(self) -> int: ...
    @property
    def n_actions(self) -> int: ...
    @property
    def comm_range_m(self) -> float: ...
    @property
    def config_path(self) -> Optional[str]: ...
    def tensors(self) -> dict[str, npt.NDArray[np.float32]]: ...
    def forward(
        self,
        obs: npt.NDArray[np.float32],
        h: npt.NDArray[np.float32],
        prev_action: npt.NDArray[np.int64],
        prev_reward: npt.NDArray[np.float32],
        prev_done: npt.NDArray[np.float32],
        comm_mask: npt.NDArray[np.float32],
    ) -> tuple[
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
        npt.NDArray[np.float32],
    ]:
        """``(logits [B, V, A], value [B, V], h_next [B, V, H], gate_prob [B, V])``."""

class Agent:
    """Drives a one-env ``Sim``'s policy vessels as ``sacmrl simulate`` does."""

    def __init__(self, policy: RustPolicy, seed: int = 0, greedy: bool = False) -> None: ...
    def reset(self, seed: Optional[int] = None) -> None: ...

def eval_maps(
    generator: str,
    n: int,
    seed: int,
    fixed_z: Optional[dict[str, float]] = None,
    env_toml: Optional[str] = None,
) -> list[str]: ...
def generator_dims(generator: str) -> list[tuple[str, str, float, float, str]]: ...
def feature_names(env_toml: Optional[str] = None) -> list[str]: ...
def sample_actions(
    logits: npt.NDArray[np.float32], seed: int = 0, greedy: bool = False
) -> npt.NDArray[np.int64]: ...
