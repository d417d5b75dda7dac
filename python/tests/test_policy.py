"""The PyTorch module equals the Rust network (logits, values, states within 1e-5), act()."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from sacmrl.policy import RustPolicy, act

torch = pytest.importorskip("torch")
from sacmrl.policy import load  # noqa: E402

POLICIES = ["policies/default", "policies/sacmrl", "policies/sacmrl-ts-land"]


def random_inputs(policy, rng, b=100, v=3):
    d, h = policy.obs_dim, policy.gru_hidden
    obs = rng.normal(0.0, 1.0, (b, v, d)).astype(np.float32)
    state = rng.uniform(-1.0, 1.0, (b, v, h)).astype(np.float32)
    prev_action = rng.integers(-1, policy.n_actions, (b, v)).astype(np.int64)
    prev_reward = rng.normal(0.0, 1.0, (b, v)).astype(np.float32)
    prev_done = rng.integers(0, 2, (b, v)).astype(np.float32)
    comm = (rng.uniform(size=(b, v, v)) < 0.6).astype(np.float32)
    comm[:, np.arange(v), np.arange(v)] = 0.0
    return obs, state, prev_action, prev_reward, prev_done, comm


def max_errors(net, rust, inputs):
    logits, value, h_next, _ = rust.forward(*inputs)
    with torch.no_grad():
        t = [torch.from_numpy(x) for x in inputs]
        tl, tv, th = net(*t)
    return (
        float(np.abs(tl.numpy() - logits).max()),
        float(np.abs(tv.numpy() - value).max()),
        float(np.abs(th.numpy() - h_next).max()),
    )


@pytest.mark.parametrize("checkpoint", POLICIES)
def test_torch_module_equals_the_rust_network_on_100_random_inputs(repo, checkpoint):
    rust = RustPolicy(repo / checkpoint)
    net = load(repo / checkpoint)
    assert isinstance(net, torch.nn.Module) and not net.training
    assert set(net.state_dict()) == set(rust.tensors())
    errors = max_errors(net, rust, random_inputs(rust, np.random.default_rng(0)))
    print(f"{checkpoint}: max |logits|, |value|, |h| error = {errors}")
    assert max(errors) < 1e-5


def test_the_safetensors_export_loads_as_the_same_module(repo, sacmrl_bin, tmp_path):
    out = tmp_path / "policy.safetensors"
    subprocess.run(
        [sacmrl_bin, "export", "--checkpoint", repo / "policies/sacmrl", "--safetensors",
         "--out", out],
        check=True,
        capture_output=True,
    )
    from safetensors.torch import load_file

    plain = load_file(out)
    rust = RustPolicy(repo / "policies/sacmrl")
    for name, value in rust.tensors().items():
        assert np.array_equal(plain[name].numpy(), value), name
    net = load(out)
    assert net.policy_version == rust.policy_version
    errors = max_errors(net, rust, random_inputs(rust, np.random.default_rng(1)))
    assert max(errors) < 1e-5


def test_act_is_seeded_and_greedy_takes_the_argmax(repo):
    rust = RustPolicy(repo / "policies/default")
    obs = np.random.default_rng(3).normal(size=(2, rust.obs_dim)).astype(np.float32)
    a1, h1, x1 = act(rust, obs, seed=4)
    a2, h2, _ = act(rust, obs, seed=4)
    assert a1.shape == (2,) and h1.shape == (2, rust.gru_hidden)
    assert np.array_equal(a1, a2) and np.array_equal(h1, h2)
    g, _, x = act(rust, obs, greedy=True)
    assert np.array_equal(g, x["logits"].argmax(axis=-1))
    # The next step takes the state and the RL² inputs.
    a3, _, _ = act(rust, obs, h1, prev_action=a1, prev_reward=[0.5, -1.0], prev_done=[0, 0])
    assert a3.shape == (2,)
