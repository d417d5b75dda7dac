"""Trained SACMRL policies from Python.

- :func:`load` — the policy as a ``torch.nn.Module`` (:class:`sacmrl.torch_policy.SacmrlPolicyNet`)
  with the trained weights: from a ``.safetensors`` file written by
  ``sacmrl export --safetensors``, or straight from a checkpoint (run directory, checkpoint
  directory such as ``policies/default``, or ``.sacmrlw`` file). Needs torch.
- :class:`RustPolicy` and :func:`act` — the same network in pure Rust (the rollout workers'
  inference), on numpy arrays, no torch needed.
- :class:`Agent` — drives the policy vessels of a :class:`~sacmrl.env.ShipEnv` or
  :class:`~sacmrl.env.ShipParallelEnv` with the RL² inputs, communication masks, recurrent
  state and seeded draws of ``sacmrl simulate`` / ``sacmrl eval``: same seed, same
  trajectory.

The network (one step, per vessel slot of ``V`` per environment): encoder
``e = tanh(W2 tanh(W1 [obs, onehot(prev_action), prev_reward, prev_done] + b1) + b2)``; gate
``p = sigmoid(w_g . e + b_g)``, on iff ``p > 0.5``; attention over the slots the comm mask
allows; ``u = e + gate * context``; GRU cell ``h' = GRU(u, h)``; ``logits = W_pi h' + b_pi``,
``value = w_v . h' + b_v``.
"""

from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING, Optional, Union

import numpy as np

from . import _core
from ._core import Agent, RustPolicy

if TYPE_CHECKING:
    from .torch_policy import SacmrlPolicyNet

PathLike = Union[str, "os.PathLike[str]"]

__all__ = ["Agent", "RustPolicy", "act", "load", "initial_state"]


def load(checkpoint: PathLike, device: str = "cpu") -> "SacmrlPolicyNet":
    """The trained network as a ``torch.nn.Module`` in eval mode.

    ``checkpoint`` is a ``.safetensors`` file (``sacmrl export --safetensors``; the model's
    sizes are in its metadata) or a checkpoint path as ``sacmrl eval --checkpoint`` takes
    it. ``state_dict()`` keys are the tensor names of the Rust weight format
    (``encoder.fc1.weight``, ..., ``gru.weight_ih``, ...).
    """
    import torch

    from .torch_policy import SacmrlPolicyNet

    path = os.fspath(checkpoint)
    if path.endswith(".safetensors"):
        from safetensors import safe_open
        from safetensors.torch import load_file

        with safe_open(path, framework="pt") as f:
            metadata = f.metadata() or {}
        if "sacmrl.model_config" not in metadata:
            raise ValueError(f"{path} has no sacmrl.model_config metadata: not a sacmrl export")
        config = json.loads(metadata["sacmrl.model_config"])
        state = load_file(path)
        version = int(metadata.get("sacmrl.policy_version", "0"))
    else:
        rust = RustPolicy(path)
        config = dict(rust.model_config())
        state = {k: torch.from_numpy(np.array(v)) for k, v in rust.tensors().items()}
        version = rust.policy_version
    net = SacmrlPolicyNet(**config)
    net.load_state_dict(state, strict=True)
    net.policy_version = version
    return net.to(device).eval()


def initial_state(policy: RustPolicy, n_envs: int, n_vessels: int) -> np.ndarray:
    """The recurrent state at the start of a task: zeros ``[n_envs, n_vessels, gru_hidden]``."""
    return np.zeros((n_envs, n_vessels, policy.gru_hidden), dtype=np.float32)


def act(
    policy: Union[RustPolicy, PathLike],
    obs: np.ndarray,
    state: Optional[np.ndarray] = None,
    *,
    prev_action: Optional[np.ndarray] = None,
    prev_reward: Optional[np.ndarray] = None,
    prev_done: Optional[np.ndarray] = None,
    comm_mask: Optional[np.ndarray] = None,
    greedy: bool = False,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """One step of the pure-Rust network for ``obs [B, V, obs_dim]`` (or ``[V, obs_dim]``).

    ``state`` is the recurrent state ``[B, V, gru_hidden]`` (zeros when ``None``: a new
    task); ``prev_action`` (-1: none), ``prev_reward`` and ``prev_done`` are the RL² inputs
    ``[B, V]`` (none / 0 / 0 when ``None``); ``comm_mask [B, V, V]`` lets vessel i read
    vessel j where ``> 0.5`` (none when ``None``). Returns ``(actions [B, V], next state,
    extras)`` with ``extras`` holding ``logits``, ``value`` and ``gate_prob``; actions are
    drawn with a ChaCha8 RNG seeded with ``seed``, or the most likely with ``greedy``.
    Shapes keep the leading ``B`` axis only when ``obs`` had it.
    """
    if not isinstance(policy, RustPolicy):
        policy = RustPolicy(os.fspath(policy))
    obs = np.asarray(obs, dtype=np.float32)
    batched = obs.ndim == 3
    if not batched:
        obs = obs[None]
    b, v, _ = obs.shape

    def arr(x, shape, dtype, fill):
        if x is None:
            return np.full(shape, fill, dtype=dtype)
        x = np.asarray(x, dtype=dtype)
        return np.ascontiguousarray(x if batched else x[None]).reshape(shape)

    h = arr(state, (b, v, policy.gru_hidden), np.float32, 0.0)
    logits, value, h_next, gate = policy.forward(
        np.ascontiguousarray(obs),
        h,
        arr(prev_action, (b, v), np.int64, -1),
        arr(prev_reward, (b, v), np.float32, 0.0),
        arr(prev_done, (b, v), np.float32, 0.0),
        arr(comm_mask, (b, v, v), np.float32, 0.0),
    )
    actions = _core.sample_actions(logits.reshape(b * v, -1), seed, greedy).reshape(b, v)
    extras = {"logits": logits, "value": value, "gate_prob": gate}
    if not batched:
        actions, h_next = actions[0], h_next[0]
        extras = {k: x[0] for k, x in extras.items()}
    return actions, h_next, extras
