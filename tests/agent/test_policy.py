"""The policy's one code path: sequences == step-by-step acting, masks reset, BC net == PPO actor, weights I/O."""
import numpy as np
import pytest
import torch

from nav_common.agent.policy import MAX_HW, MIN_HW, Policy, PolicyConfig, export_weights, first_conv, import_weights

torch.set_num_threads(1)

HW = (40, 40)  # small enough to keep the tests fast


def make_policy(rnn="gru", critic=True, seed=0, **kw):
    torch.manual_seed(seed)
    return Policy(PolicyConfig(depth=HW, rnn=rnn, hidden=32, critic=critic, **kw))


def random_inputs(T, N, seed=1, rgb=False):
    g = torch.Generator().manual_seed(seed)
    obs = {"depth": torch.rand(T, N, *HW, 1, generator=g),
           "pointgoal": torch.randn(T, N, 2, generator=g) * torch.tensor([3.0, 2.0])}
    if rgb:
        obs["rgb"] = torch.randint(0, 256, (T, N, *HW, 3), generator=g, dtype=torch.uint8)
    prev = torch.randint(0, 4, (T, N), generator=g)
    masks = torch.ones(T, N)
    return obs, prev, masks


@pytest.mark.parametrize("rnn,layers", [("gru", 1), ("lstm", 1), ("lstm", 2)])
def test_sequence_equals_step_by_step(rnn, layers):
    policy = make_policy(rnn, rnn_layers=layers)
    T, N = 12, 3
    obs, prev, masks = random_inputs(T, N)
    masks[0, 1] = 0  # env 1 starts an episode at t = 0
    masks[5, 0] = 0  # env 0 resets mid-sequence
    masks[9, 2] = 0
    masks[9, 0] = 0
    h0 = torch.randn(policy.num_recurrent_layers, N, 32)  # a non-zero carried-in state
    assert h0.shape == policy.initial_hidden(N).shape

    with torch.no_grad():
        logits_seq, values_seq, h_seq = policy(obs, prev, masks, h0)
    assert logits_seq.shape == (T, N, 4) and values_seq.shape == (T, N) and h_seq.shape == h0.shape

    h_fwd, h_act = h0, h0
    for t in range(T):
        step = {k: v[t] for k, v in obs.items()}
        with torch.no_grad():
            lg, v, h_fwd = policy({k: x[None] for k, x in step.items()}, prev[t:t + 1], masks[t:t + 1], h_fwd)
        torch.testing.assert_close(lg[0], logits_seq[t], atol=1e-5, rtol=0)
        torch.testing.assert_close(v[0], values_seq[t], atol=1e-5, rtol=0)
        a, logp, val, h_act = policy.act(step, prev[t], masks[t], h_act)
        expected_logp = torch.log_softmax(logits_seq[t], -1).gather(-1, a[:, None])[:, 0]
        torch.testing.assert_close(logp, expected_logp, atol=1e-5, rtol=0)
        torch.testing.assert_close(val, values_seq[t], atol=1e-5, rtol=0)
    torch.testing.assert_close(h_fwd, h_seq, atol=1e-5, rtol=0)
    torch.testing.assert_close(h_act, h_seq, atol=1e-5, rtol=0)


@pytest.mark.parametrize("rnn", ["gru", "lstm"])
def test_mask_zero_resets_history(rnn):
    """Two envs with different histories produce identical outputs from the step where both reset."""
    policy = make_policy(rnn)
    T = 8
    obs, prev, masks = random_inputs(T, 2, seed=3)
    reset = 4
    for k in obs:  # same observations/actions from `reset` on, different before
        obs[k][reset:, 1] = obs[k][reset:, 0]
    prev[reset:, 1] = prev[reset:, 0]
    prev[reset, 1] = (prev[reset, 0] + 1) % 4  # prev action at the reset step must be ignored too
    masks[reset] = 0
    h0 = torch.randn(policy.num_recurrent_layers, 2, 32)
    with torch.no_grad():
        logits, values, h = policy(obs, prev, masks, h0)
    assert not torch.allclose(logits[reset - 1, 0], logits[reset - 1, 1], atol=1e-4)  # histories differ
    torch.testing.assert_close(logits[reset:, 0], logits[reset:, 1], atol=1e-6, rtol=0)
    torch.testing.assert_close(values[reset:, 0], values[reset:, 1], atol=1e-6, rtol=0)
    torch.testing.assert_close(h[:, 0], h[:, 1], atol=1e-6, rtol=0)
    # A reset also equals starting from the zero state.
    with torch.no_grad():
        logits0, _, _ = policy({k: v[reset:, :1] for k, v in obs.items()}, prev[reset:, :1], masks[reset:, :1],
                               policy.initial_hidden(1))
    torch.testing.assert_close(logits0[:, 0], logits[reset:, 0], atol=1e-6, rtol=0)


def test_bc_net_is_ppo_actor():
    ppo, bc = make_policy(critic=True), make_policy(critic=False)
    ppo_shapes = {k: v.shape for k, v in ppo.state_dict().items()}
    bc_shapes = {k: v.shape for k, v in bc.state_dict().items()}
    assert {k for k in ppo_shapes if k.startswith("critic.")} == {"critic.weight", "critic.bias"}
    assert bc_shapes == {k: s for k, s in ppo_shapes.items() if not k.startswith("critic.")}
    obs, prev, masks = random_inputs(3, 2)
    logits, value, h = bc(obs, prev, masks, bc.initial_hidden(2))
    assert value is None and logits.shape == (3, 2, 4)
    a, logp, v, _ = bc.act({k: x[0] for k, x in obs.items()}, prev[0], masks[0], bc.initial_hidden(2))
    assert v is None and a.shape == (2,) and a.dtype == torch.int64
    # Same init seed -> the BC net is literally the PPO actor (critic is created last).
    for k, x in bc.state_dict().items():
        torch.testing.assert_close(x, ppo.state_dict()[k])


@pytest.mark.parametrize("rnn", ["gru", "lstm"])
def test_export_import_round_trip(rnn):
    src, dst = make_policy(rnn, seed=0), make_policy(rnn, seed=1)
    w = export_weights(src)
    assert all(isinstance(v, np.ndarray) for v in w.values())
    # Read-only arrays, as a zero-copy wire decoder would hand them over.
    ro = {k: np.frombuffer(v.tobytes(), dtype=v.dtype).reshape(v.shape) for k, v in w.items()}
    import_weights(dst, ro)
    obs, prev, masks = random_inputs(5, 2)
    h0 = src.initial_hidden(2)
    with torch.no_grad():
        a, b = src(obs, prev, masks, h0), dst(obs, prev, masks, h0)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1]) and torch.equal(a[2], b[2])


def test_import_mismatches_raise():
    policy = make_policy()
    w = export_weights(policy)
    bad = dict(w)
    bad["actor.weight"] = np.zeros((5, 32), dtype=np.float32)
    with pytest.raises(ValueError, match="actor.weight"):
        import_weights(policy, bad)
    bad = dict(w)
    del bad["goal_fc.bias"]
    with pytest.raises(ValueError, match="goal_fc.bias"):
        import_weights(policy, bad)
    with pytest.raises(ValueError, match="critic"):  # PPO weights into a BC net
        import_weights(make_policy(critic=False), w)


def test_rgb_resnet_and_sampling():
    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=(32, 32), rgb=True, encoder="resnet", hidden=32, rnn="lstm"))
    obs, prev, masks = random_inputs(2, 3, rgb=True)
    obs = {k: (v[:, :, :32, :32] if v.dim() == 5 else v) for k, v in obs.items()}
    logits, values, h = policy(obs, prev, masks, policy.initial_hidden(3))
    assert logits.shape == (2, 3, 4) and values.shape == (2, 3) and h.shape == (2, 3, 32)
    step = {k: v[0] for k, v in obs.items()}
    a1 = policy.act(step, prev[0], masks[0], policy.initial_hidden(3), generator=torch.Generator().manual_seed(7))[0]
    a2 = policy.act(step, prev[0], masks[0], policy.initial_hidden(3), generator=torch.Generator().manual_seed(7))[0]
    assert torch.equal(a1, a2)
    ad = policy.act(step, prev[0], masks[0], policy.initial_hidden(3), deterministic=True)[0]
    assert torch.equal(ad, logits[0].argmax(-1))


def test_habitat_goal_key_accepted():
    policy = make_policy()
    obs, prev, masks = random_inputs(2, 2)
    h = policy.initial_hidden(2)
    with torch.no_grad():
        a = policy(obs, prev, masks, h)[0]
        b = policy({"depth": obs["depth"], "pointgoal_with_gps_compass": obs["pointgoal"]}, prev, masks, h)[0]
    assert torch.equal(a, b)


# ---- any camera resolution -------------------------------------------------------------------------------------
SIZES = [(16, 16), (24, 24), (32, 32), (40, 40), (64, 64), (128, 128), (256, 256), (24, 64), (100, 17)]


@pytest.mark.parametrize("encoder", ["cnn", "resnet"])
@pytest.mark.parametrize("hw", SIZES, ids=lambda hw: f"{hw[0]}x{hw[1]}")
def test_every_resolution_runs_forward_and_backward(encoder, hw):
    torch.manual_seed(0)
    rgb = hw[0] != hw[1]  # the non-square sizes also carry RGB
    policy = Policy(PolicyConfig(depth=hw, rgb=rgb, encoder=encoder, hidden=16, rnn="lstm"))
    T, N = 2, 2
    g = torch.Generator().manual_seed(1)
    obs = {"depth": torch.rand(T, N, *hw, 1, generator=g), "pointgoal": torch.randn(T, N, 2, generator=g)}
    if rgb:
        obs["rgb"] = torch.randint(0, 256, (T, N, *hw, 3), generator=g, dtype=torch.uint8)
    logits, values, h = policy(obs, torch.zeros(T, N, dtype=torch.long), torch.ones(T, N), policy.initial_hidden(N))
    assert logits.shape == (T, N, 4) and values.shape == (T, N) and h.shape == (2, N, 16)
    (logits.logsumexp(-1).sum() + values.sum()).backward()
    first = next(p for p in policy.encoder.parameters() if p.dim() == 4)  # the first conv sees the image
    assert first.grad is not None and torch.isfinite(first.grad).all() and first.grad.abs().sum() > 0


def test_first_conv_is_habitats_from_36_px_and_leaves_a_map_below():
    for n in range(MIN_HW, MAX_HW + 1):
        k, s = first_conv(n)
        out = ((((n - k) // s + 1) - 4) // 2 + 1) - 2  # after 8/4-like, 4/2 and 3/1
        assert out >= 1, n
        if n >= 36:
            assert (k, s) == (8, 4)


@pytest.mark.parametrize("depth", [(15, 64), (64, 257), (8, 8)])
def test_out_of_range_resolution_is_one_line_error(depth):
    with pytest.raises(ValueError, match=r"policy\.depth .* must each be in \[16, 256\]") as e:
        Policy(PolicyConfig(depth=depth))
    assert "\n" not in str(e.value)


def test_paper_preset_is_ddppo_and_runs():
    cfg = PolicyConfig.preset("paper", depth=(64, 64), critic=True)
    assert (cfg.encoder, cfg.rnn, cfg.rnn_layers, cfg.hidden, cfg.visual_features) == ("resnet50", "lstm", 2, 512, 512)
    assert PolicyConfig.preset("cpu") == PolicyConfig()  # the CPU default has a name too
    torch.manual_seed(0)
    policy = Policy(cfg)
    g = torch.Generator().manual_seed(0)
    obs = {"depth": torch.rand(2, 64, 64, 1, generator=g), "pointgoal": torch.randn(2, 2, generator=g)}
    h0 = policy.initial_hidden(2)
    assert h0.shape == (4, 2, 512)  # 2 LSTM layers, h and c
    a, logp, v, h = policy.act(obs, torch.zeros(2, dtype=torch.long), torch.zeros(2), h0)
    assert a.shape == (2,) and torch.isfinite(logp).all() and v.shape == (2,) and h.shape == (4, 2, 512)
    assert not torch.equal(h, h0)
    with pytest.raises(ValueError, match="encoder=resnet50 .* at least 64x64"):
        Policy(PolicyConfig.preset("paper", depth=(32, 32)))
    with pytest.raises(ValueError, match="unknown policy preset 'huge'"):
        PolicyConfig.preset("huge")
