"""The SACMRL policy network as a PyTorch module (the layers of ``sacmrl-infer``'s
``Policy::forward_step``, parameter names of its weight format)."""

from __future__ import annotations

import math
from typing import Optional

import torch
from torch import nn


class _Encoder(nn.Module):
    def __init__(self, input_dim: int, hidden: int, thought_dim: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(input_dim, hidden)
        self.fc2 = nn.Linear(hidden, thought_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.fc2(torch.tanh(self.fc1(x))))


class _Attention(nn.Module):
    def __init__(self, thought_dim: int, attention_dim: int) -> None:
        super().__init__()
        self.query = nn.Linear(thought_dim, attention_dim, bias=False)
        self.key = nn.Linear(thought_dim, attention_dim, bias=False)
        self.value = nn.Linear(thought_dim, thought_dim, bias=False)


class SacmrlPolicyNet(nn.Module):
    """One recurrent step of the shared multi-vessel actor-critic.

    ``forward(obs [B, V, obs_dim], h [B, V, gru_hidden], prev_action [B, V] (long, -1 for
    none), prev_reward [B, V], prev_done [B, V], comm_mask [B, V, V])`` returns
    ``(logits [B, V, n_actions], value [B, V], h_next [B, V, gru_hidden])``. The gate
    (``gate.*``) switches a vessel's attention context on where its probability is above 0.5
    (a hard decision, as in the Rust network); :meth:`gate_prob` gives the probability.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int = 5,
        encoder_hidden: int = 64,
        thought_dim: int = 64,
        gru_hidden: int = 64,
        attention_dim: int = 32,
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.gru_hidden = gru_hidden
        self.attention_dim = attention_dim
        self.policy_version = 0
        self.encoder = _Encoder(obs_dim + n_actions + 2, encoder_hidden, thought_dim)
        self.gate = nn.Linear(thought_dim, 1)
        self.attention = _Attention(thought_dim, attention_dim)
        self.gru = nn.GRUCell(thought_dim, gru_hidden)
        self.policy_head = nn.Linear(gru_hidden, n_actions)
        self.value_head = nn.Linear(gru_hidden, 1)

    def initial_state(self, n_envs: int, n_vessels: int) -> torch.Tensor:
        """Zeros ``[n_envs, n_vessels, gru_hidden]``: the state at the start of a task."""
        p = self.value_head.weight
        return torch.zeros(n_envs, n_vessels, self.gru_hidden, dtype=p.dtype, device=p.device)

    def thought(
        self,
        obs: torch.Tensor,
        prev_action: torch.Tensor,
        prev_reward: torch.Tensor,
        prev_done: torch.Tensor,
    ) -> torch.Tensor:
        one_hot = torch.zeros(*prev_action.shape, self.n_actions, dtype=obs.dtype, device=obs.device)
        acted = prev_action >= 0
        one_hot[acted] = nn.functional.one_hot(prev_action[acted].long(), self.n_actions).to(obs.dtype)
        x = torch.cat([obs, one_hot, prev_reward.unsqueeze(-1), prev_done.unsqueeze(-1)], dim=-1)
        return self.encoder(x)

    def gate_prob(self, thought: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.gate(thought)).squeeze(-1)

    def forward(
        self,
        obs: torch.Tensor,
        h: torch.Tensor,
        prev_action: torch.Tensor,
        prev_reward: torch.Tensor,
        prev_done: torch.Tensor,
        comm_mask: Optional[torch.Tensor] = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        b, v, _ = obs.shape
        e = self.thought(obs, prev_action, prev_reward, prev_done)
        gate_on = (self.gate_prob(e) > 0.5).to(e.dtype)
        q = self.attention.query(e)
        k = self.attention.key(e)
        m = self.attention.value(e)
        if comm_mask is None:
            allowed = torch.zeros(b, v, v, dtype=torch.bool, device=obs.device)
        else:
            allowed = comm_mask > 0.5
        scores = torch.matmul(q, k.transpose(-1, -2)) / math.sqrt(self.attention_dim)
        scores = scores.masked_fill(~allowed, float("-inf"))
        any_neighbour = allowed.any(dim=-1, keepdim=True)
        weights = torch.softmax(scores.masked_fill(~any_neighbour, 0.0), dim=-1)
        weights = weights * any_neighbour.to(weights.dtype)
        context = torch.matmul(weights, m)
        u = e + gate_on.unsqueeze(-1) * context
        h_next = self.gru(u.reshape(b * v, -1), h.reshape(b * v, -1)).reshape(b, v, -1)
        logits = self.policy_head(h_next)
        value = self.value_head(h_next).squeeze(-1)
        return logits, value, h_next
