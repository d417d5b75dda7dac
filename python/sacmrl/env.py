"""Gymnasium and PettingZoo environments over sacmrl's Rust simulator.

Where the episodes come from (the same keywords for every environment, one of):

- ``scenario``: a scenario file (TOML, the format of ``configs/scenarios``), or
  ``scenario_toml``: its text;
- ``generator``: a generator name (``water-area-a``, ``high-risk``, ``long-range``,
  ``mixed``) whose z is drawn per episode from the env's seeded RNG, with ``fixed_z``
  (``{"dcpa_m": 0.5, ...}``) holding dimensions or ``z`` holding all of them;
- ``config``: a training config file or checkpoint directory (its ``[task]`` and ``[env]``),
  or ``config_toml``: a config's text.

The env config (time step, collision model, observation and reward presets) is
``env_config`` (an env config file), else the training config's ``[env]``, else the defaults;
``reward="paper"`` or ``"shaped"`` picks the reward preset.

Observations are the simulator's own feature vector (``feature_names()``), float32, in the
own ship's frame, each feature clipped to ``[-clip, clip]`` (the env config's
``[observation] clip``). The simulator computes observations only for vessels that still act:
the observation returned with the step that ends a vessel's episode is all zeros. Actions are ``Discrete(5)``: rudder -35, -15, 0, 15, 35 degrees.
``terminated`` is an ending of the task (goal, collision, out of area); ``truncated`` is the
step limit. Determinism: the same seed gives the same episodes, bit for bit.
"""

from __future__ import annotations

import json
import os
from typing import Any, Optional, Sequence, Union

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _core

PathLike = Union[str, "os.PathLike[str]"]

_AUTORESET_CODE = {
    AutoresetMode.NEXT_STEP: 1,
    AutoresetMode.SAME_STEP: 2,
}


def _read(path: Optional[PathLike]) -> Optional[str]:
    if path is None:
        return None
    with open(path, encoding="utf-8") as f:
        return f.read()


def _sim_kwargs(
    scenario: Optional[PathLike] = None,
    *,
    scenario_toml: Optional[str] = None,
    scenario_name: Optional[str] = None,
    generator: Optional[str] = None,
    z: Optional[Sequence[float]] = None,
    fixed_z: Optional[dict] = None,
    config: Optional[PathLike] = None,
    config_toml: Optional[str] = None,
    env_config: Optional[PathLike] = None,
    reward: Optional[str] = None,
) -> dict:
    if scenario is not None:
        scenario_toml = _read(scenario)
        scenario_name = scenario_name or os.fspath(scenario)
    return {
        "scenario_toml": scenario_toml,
        "scenario_name": scenario_name,
        "generator": generator,
        "z": None if z is None else [float(v) for v in z],
        "fixed_z": None if fixed_z is None else {k: float(v) for k, v in fixed_z.items()},
        "config_path": None if config is None else os.fspath(config),
        "config_toml": config_toml,
        "env_toml": _read(env_config),
        "reward": reward,
    }


def _entropy_seed() -> int:
    return int(np.random.SeedSequence().entropy) % (2**64)


def feature_names(env_config: Optional[PathLike] = None) -> list[str]:
    """The name of every observation feature, in order, for an env config (else the
    defaults)."""
    return _core.feature_names(_read(env_config))


def _observation_space(sim: _core.Sim) -> spaces.Box:
    # The simulator clips every feature to [-clip, clip] (`[observation] clip`, default 5).
    clip = float(json.loads(sim.env_json)["observation"]["clip"])
    return spaces.Box(-clip, clip, shape=(sim.obs_dim,), dtype=np.float32)


class ShipEnv(gymnasium.Env):
    """One own ship (the scenario's first ``policy`` vessel) among scripted vessels.

    The scenario's other policy vessels are steered by ``others`` (``goal-seeking``,
    ``keep-course`` or ``vo``). See the module docs for the episode sources and the env
    config.

    ``info`` (from ``reset`` and ``step``): ``step``; ``outcome`` (``None`` while the own ship
    sails, then ``goal``, ``vessel-collision``, ``obstacle-collision``, ``out-of-area`` or
    ``timeout``); ``min_separation_m`` (smallest distance to any other vessel so far);
    ``encounters`` (per other vessel: ``name``, ``distance_m``, ``dcpa_m``, ``tcpa_s``,
    ``colregs_class`` of Rules 13-15); ``dcpa_m``, ``tcpa_s`` (arrays over the other vessels)
    and ``colregs_class`` (list); at the episode's end ``episode``: the summary of every
    vessel, as ``sacmrl simulate`` writes it.

    ``render()`` (``render_mode="rgb_array"``) returns the path diagram so far as an
    ``[height, width, 3]`` uint8 array, the picture of ``sacmrl simulate``'s path.png.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: Optional[PathLike] = None,
        *,
        scenario_toml: Optional[str] = None,
        scenario_name: Optional[str] = None,
        generator: Optional[str] = None,
        z: Optional[Sequence[float]] = None,
        fixed_z: Optional[dict] = None,
        config: Optional[PathLike] = None,
        config_toml: Optional[str] = None,
        env_config: Optional[PathLike] = None,
        reward: Optional[str] = None,
        others: str = "goal-seeking",
        render_mode: Optional[str] = None,
        render_width_px: int = 800,
        record: bool = False,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        self.render_mode = render_mode
        self._render_width_px = render_width_px
        self._sim = _core.Sim(
            1,
            **_sim_kwargs(
                scenario,
                scenario_toml=scenario_toml,
                scenario_name=scenario_name,
                generator=generator,
                z=z,
                fixed_z=fixed_z,
                config=config,
                config_toml=config_toml,
                env_config=env_config,
                reward=reward,
            ),
            single_agent=True,
            others=others,
            record=record or render_mode is not None,
            seed=_entropy_seed(),
        )
        self.observation_space = _observation_space(self._sim)
        self.action_space = spaces.Discrete(_core.N_ACTIONS)
        self._act = np.zeros(1, dtype=np.int64)
        self._obs = np.zeros((1, self._sim.obs_dim), dtype=np.float32)
        self._rew = np.zeros(1, dtype=np.float32)
        self._term = np.zeros(1, dtype=bool)
        self._trunc = np.zeros(1, dtype=bool)

    @property
    def sim(self) -> _core.Sim:
        """The Rust simulator behind this env (one episode)."""
        return self._sim

    def reset(
        self, *, seed: Optional[int] = None, options: Optional[dict] = None
    ) -> tuple[np.ndarray, dict]:
        """Starts a new episode. With ``seed`` the episode (and every later one until the
        next seed) is fixed by it; without, the next episode of the current stream."""
        super().reset(seed=seed)
        self._sim.reset(seed=None if seed is None else int(seed) % (2**64))
        self._obs[0] = self._sim.own_obs()[0]
        return self._obs[0].copy(), self._info(None)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._act[0] = int(action)
        ended = self._sim.step(self._act, self._obs, self._rew, self._term, self._trunc, 0)
        episode = json.loads(self._sim.finished_json())[0] if ended else None
        return (
            self._obs[0].copy(),
            float(self._rew[0]),
            bool(self._term[0]),
            bool(self._trunc[0]),
            self._info(episode),
        )

    def _info(self, episode: Optional[dict]) -> dict:
        own = self._sim.own_index(0)
        vessel = self._sim.vessels(0)[own]
        encounters = self._sim.encounters(0, own)
        info = {
            "step": self._sim.step_count(0),
            "outcome": None if vessel["status"] == "active" else vessel["status"],
            "min_separation_m": vessel["min_separation_m"],
            "encounters": encounters,
            "dcpa_m": np.array([e["dcpa_m"] for e in encounters]),
            "tcpa_s": np.array([e["tcpa_s"] for e in encounters]),
            "colregs_class": [e["colregs_class"] for e in encounters],
        }
        if episode is not None:
            info["episode"] = episode
        return info

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode is None:
            gymnasium.logger.warn("render() without render_mode='rgb_array' draws nothing")
            return None
        return self._sim.render_rgb(self._render_width_px)

    def scenario_toml(self) -> str:
        """The running episode's scenario as a scenario file (``sacmrl simulate --scenario``)."""
        return self._sim.scenario_toml(0)


try:
    from pettingzoo import ParallelEnv as _ParallelEnv
except ImportError:  # pettingzoo is optional
    _ParallelEnv = object  # type: ignore[assignment,misc]


class ShipParallelEnv(_ParallelEnv):  # type: ignore[misc,valid-type]
    """Every ``policy`` vessel of the scenario is an agent (PettingZoo's parallel API).

    Agents are named by the scenario's vessel names for a fixed scenario (``R``, ``G``,
    ``W`` on Water Area B), else ``vessel_0``, ``vessel_1``, ... by slot. An agent leaves
    ``agents`` after the step that ends its episode (goal, collision, out of area:
    ``terminations``; step limit: ``truncations``). ``infos[agent]`` has ``outcome``,
    ``min_separation_m`` and ``encounters`` as in :class:`ShipEnv`. Needs ``pettingzoo``.
    """

    metadata = {"name": "sacmrl_ship_parallel_v0", "render_modes": ["rgb_array"]}

    def __init__(
        self,
        scenario: Optional[PathLike] = None,
        *,
        scenario_toml: Optional[str] = None,
        scenario_name: Optional[str] = None,
        generator: Optional[str] = None,
        z: Optional[Sequence[float]] = None,
        fixed_z: Optional[dict] = None,
        config: Optional[PathLike] = None,
        config_toml: Optional[str] = None,
        env_config: Optional[PathLike] = None,
        reward: Optional[str] = None,
        render_mode: Optional[str] = None,
        render_width_px: int = 800,
        record: bool = False,
    ) -> None:
        if _ParallelEnv is object:
            raise ImportError("ShipParallelEnv needs pettingzoo (pip install pettingzoo)")
        kwargs = _sim_kwargs(
            scenario,
            scenario_toml=scenario_toml,
            scenario_name=scenario_name,
            generator=generator,
            z=z,
            fixed_z=fixed_z,
            config=config,
            config_toml=config_toml,
            env_config=env_config,
            reward=reward,
        )
        self.render_mode = render_mode
        self._render_width_px = render_width_px
        self._sim = _core.Sim(
            1,
            **kwargs,
            single_agent=False,
            record=record or render_mode is not None,
            seed=_entropy_seed(),
        )
        v_n = self._sim.max_vessels
        if kwargs["scenario_toml"] is not None:
            self.possible_agents = [v["name"] for v in self._sim.vessels(0)]
        else:
            self.possible_agents = [f"vessel_{i}" for i in range(v_n)]
        self._slot = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space = _observation_space(self._sim)
        self._act_space = spaces.Discrete(_core.N_ACTIONS)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        self.agents: list[str] = []
        self._actions = np.full(v_n, 2, dtype=np.int64)

    @property
    def sim(self) -> _core.Sim:
        """The Rust simulator behind this env (one episode)."""
        return self._sim

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_space

    def reset(
        self, seed: Optional[int] = None, options: Optional[dict] = None
    ) -> tuple[dict, dict]:
        self._sim.reset(seed=None if seed is None else int(seed) % (2**64))
        obs, _, _, _, active, _ = self._sim.slot_outputs()
        self.agents = [a for a in self.possible_agents if active[0, self._slot[a]]]
        return (
            {a: obs[0, self._slot[a]] for a in self.agents},
            {a: self._agent_info(a) for a in self.agents},
        )

    def step(self, actions: dict) -> tuple[dict, dict, dict, dict, dict]:
        self._actions[:] = 2
        for a, act in actions.items():
            self._actions[self._slot[a]] = int(act)
        ended = self._sim.step_slots(self._actions)
        obs, reward, done, truncated, active, _ = self._sim.slot_outputs()
        episode = json.loads(self._sim.finished_json())[0] if ended else None
        observations, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for a in self.agents:
            s = self._slot[a]
            observations[a] = obs[0, s]
            rewards[a] = float(reward[0, s])
            truncs[a] = bool(truncated[0, s])
            terms[a] = bool(done[0, s]) and not truncs[a]
            infos[a] = self._agent_info(a)
            if episode is not None:
                infos[a]["episode"] = episode
        self.agents = [a for a in self.agents if active[0, self._slot[a]]]
        return observations, rewards, terms, truncs, infos

    def _agent_info(self, agent: str) -> dict:
        s = self._slot[agent]
        vessel = self._sim.vessels(0)[s]
        return {
            "outcome": None if vessel["status"] == "active" else vessel["status"],
            "min_separation_m": vessel["min_separation_m"],
            "encounters": self._sim.encounters(0, s),
        }

    def render(self) -> Optional[np.ndarray]:
        if self.render_mode is None:
            return None
        return self._sim.render_rgb(self._render_width_px)

    def close(self) -> None:
        pass


class ShipVectorEnv(VectorEnv):
    """``num_envs`` :class:`ShipEnv` episodes stepped together by the Rust ``BatchEnv``.

    One call of ``step`` steps every environment in Rust and writes the observations,
    rewards and flags straight into numpy arrays (no Python loop over environments).
    Autoreset follows Gymnasium 1.x: ``AutoresetMode.NEXT_STEP`` (the default: the step
    after an episode's last one starts the next episode, ignores its action and returns the
    first observation with reward 0) or ``AutoresetMode.SAME_STEP`` (the last step already
    returns the next episode's first observation; ``info["final_obs"]`` and
    ``info["final_info"]`` hold the last one). ``reset(seed=s)`` seeds environment ``i``
    with ``s + i``.

    ``info`` has, on the step an episode ends and only then, arrays with masks
    (``info["_outcome"]``, ...): ``outcome``, ``success``, ``episode_return``,
    ``episode_steps``, ``min_separation_m`` of the own ship.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 64,
        scenario: Optional[PathLike] = None,
        *,
        scenario_toml: Optional[str] = None,
        scenario_name: Optional[str] = None,
        generator: Optional[str] = None,
        z: Optional[Sequence[float]] = None,
        fixed_z: Optional[dict] = None,
        config: Optional[PathLike] = None,
        config_toml: Optional[str] = None,
        env_config: Optional[PathLike] = None,
        reward: Optional[str] = None,
        others: str = "goal-seeking",
        autoreset_mode: Union[AutoresetMode, str] = AutoresetMode.NEXT_STEP,
        copy: bool = True,
        render_mode: Optional[str] = None,
    ) -> None:
        mode = AutoresetMode(autoreset_mode)
        if mode not in _AUTORESET_CODE:
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, not {mode}")
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self._autoreset = _AUTORESET_CODE[mode]
        self.render_mode = render_mode
        self.num_envs = int(num_envs)
        self._sim = _core.Sim(
            self.num_envs,
            **_sim_kwargs(
                scenario,
                scenario_toml=scenario_toml,
                scenario_name=scenario_name,
                generator=generator,
                z=z,
                fixed_z=fixed_z,
                config=config,
                config_toml=config_toml,
                env_config=env_config,
                reward=reward,
            ),
            single_agent=True,
            others=others,
            seed=_entropy_seed(),
        )
        d = self._sim.obs_dim
        self.single_observation_space = _observation_space(self._sim)
        self.single_action_space = spaces.Discrete(_core.N_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._copy = copy
        n = self.num_envs
        self._obs = np.zeros((n, d), dtype=np.float32)
        self._rew = np.zeros(n, dtype=np.float32)
        self._term = np.zeros(n, dtype=bool)
        self._trunc = np.zeros(n, dtype=bool)
        self._vessels = np.array([self._sim.n_vessels(e) for e in range(n)])

    @property
    def sim(self) -> _core.Sim:
        """The Rust simulator behind this env."""
        return self._sim

    def reset(
        self,
        *,
        seed: Optional[Union[int, Sequence[Optional[int]]]] = None,
        options: Optional[dict] = None,
    ) -> tuple[np.ndarray, dict]:
        if seed is None or isinstance(seed, (int, np.integer)):
            if seed is not None:
                self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(
                    int(seed)
                )
            self._sim.reset(seed=None if seed is None else int(seed) % (2**64))
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"{len(seeds)} seeds for {self.num_envs} envs")
            for e, s in enumerate(seeds):
                # The sim seeds env e with seed + e.
                self._sim.reset(
                    seed=None if s is None else (int(s) - e) % (2**64), envs=[e]
                )
        self._obs[:] = self._sim.own_obs()
        self._vessels = np.array([self._sim.n_vessels(e) for e in range(self.num_envs)])
        return (self._obs.copy() if self._copy else self._obs), {}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        a = np.ascontiguousarray(actions, dtype=np.int64).reshape(self.num_envs)
        ended = self._sim.step(a, self._obs, self._rew, self._term, self._trunc, self._autoreset)
        info = self._episode_info() if ended else {}
        if self._copy:
            return self._obs.copy(), self._rew.copy(), self._term.copy(), self._trunc.copy(), info
        return self._obs, self._rew, self._term, self._trunc, info

    def _episode_info(self) -> dict:
        n = self.num_envs
        mask = np.zeros(n, dtype=bool)
        outcome = np.full(n, None, dtype=object)
        success = np.zeros(n, dtype=bool)
        ret = np.zeros(n, dtype=np.float64)
        steps = np.zeros(n, dtype=np.int64)
        min_sep = np.full(n, np.nan)
        for ep in json.loads(self._sim.finished_json()):
            e = ep["env_index"]
            own = next(v for v in ep["vessels"] if v["is_agent"])
            mask[e] = True
            outcome[e] = own["outcome"]
            success[e] = ep["success"]
            ret[e] = own["episode_return"]
            steps[e] = own["steps"]
            min_sep[e] = own["min_separation_m"]
        info = {}
        for key, value in (
            ("outcome", outcome),
            ("success", success),
            ("episode_return", ret),
            ("episode_steps", steps),
            ("min_separation_m", min_sep),
        ):
            info[key] = value
            info["_" + key] = mask.copy()
        if self._autoreset == _AUTORESET_CODE[AutoresetMode.SAME_STEP]:
            final = self._sim.final_obs()
            final_obs = np.full(n, None, dtype=object)
            final_info = {k: v for k, v in info.items()}
            for e in np.flatnonzero(mask):
                final_obs[e] = final[e]
            info["final_obs"] = final_obs
            info["_final_obs"] = mask.copy()
            info["final_info"] = final_info
            info["_final_info"] = mask.copy()
        return info

    def vessels_per_env(self) -> np.ndarray:
        """Vessels in each env's current episode (for counting vessel-steps)."""
        return np.array([self._sim.n_vessels(e) for e in range(self.num_envs)])

    def close_extras(self, **kwargs: Any) -> None:
        pass
