"""The optimised update path (masked GRU, channels-last encoder, padded-mask trick, fused Adam, batched metrics)
computes the reference path's function: same losses, gradients and updated weights up to float32 rounding."""
import copy

import pytest
import torch

from nav_common.agent.fast_rnn import masked_gru
from nav_common.agent.policy import Policy, PolicyConfig
from nav_learner.ppo import PPOConfig, load_optimizer_state, make_optimizer, ppo_update
from tests.agent.test_ppo import HW, _pad_env, collect

torch.set_num_threads(1)

LOSS_TOL = 1e-5  # the bound on the metrics (losses, kl, grad norm) between the two paths
# 4 epochs x 2 minibatches of Adam at lr 1e-3: each step moves a weight by <= ~lr, so 1e-5 is 1 % of ONE step -
# a disagreement in any gradient's sign or scale would show orders of magnitude above it.
WEIGHT_TOL = 1e-5


def _grads(policy, x, h0, masks, run):
    policy.zero_grad()
    x = x.clone().requires_grad_()
    h0 = h0.clone().requires_grad_()
    g = torch.Generator().manual_seed(5)
    out, h = run(x, h0, masks)
    ((out * torch.randn(out.shape, generator=g)).sum() + (h * torch.randn(h.shape, generator=g)).sum()).backward()
    return [out.detach(), h.detach(), x.grad, h0.grad] + [p.grad.clone() for p in policy.rnn.parameters()]


@pytest.mark.parametrize("layers", [1, 2])
def test_masked_gru_equals_segmented_nn_gru(layers):
    """Outputs, final state and every gradient (input, carried-in state, 4 weights a layer) agree with the
    reference segment loop, across resets at t = 0 and mid-sequence and an all-reset step."""
    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=(32, 32), hidden=24, rnn_layers=layers))
    for name, p in policy.rnn.named_parameters():  # non-zero biases, so the b_hn-inside-r term is exercised
        if "bias" in name:
            torch.nn.init.normal_(p, std=0.3)
    T, N = 11, 4
    g = torch.Generator().manual_seed(1)
    x = torch.randn(T, N, policy.rnn.input_size, generator=g)
    h0 = torch.randn(layers, N, 24, generator=g)
    masks = (torch.rand(T, N, generator=g) > 0.3).float()
    masks[0, 0], masks[6] = 0, 0
    ref = _grads(policy, x, h0, masks, lambda x, h, m: policy.set_fast(False)._run_rnn(x, h, m))
    new = _grads(policy, x, h0, masks, lambda x, h, m: masked_gru(policy.rnn, x, h, m))
    for a, b in zip(ref, new):
        torch.testing.assert_close(b, a, atol=2e-6, rtol=1e-5)
    with torch.no_grad():  # the inference branch (no saved buffers) gives the same numbers
        out, h = masked_gru(policy.rnn, x, h0, masks)
    torch.testing.assert_close(out, new[0], atol=0, rtol=0)
    torch.testing.assert_close(h, new[1], atol=0, rtol=0)


@pytest.mark.parametrize("hw", [(32, 32), (40, 64)])
def test_fast_encoder_equals_reference(hw):
    """32x32: the last conv becomes a Linear; 40x64: it stays a conv (channels-last only)."""
    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=hw, hidden=16))
    assert policy.encoder.last_as_linear == (hw == (32, 32))
    x = torch.rand(6, *hw, 1).permute(0, 3, 1, 2)
    out = {}
    for fast in (False, True):
        policy.set_fast(fast).zero_grad()
        y = policy.encoder(x)
        (y * torch.linspace(-1, 1, y.shape[-1])).sum().backward()
        out[fast] = [y.detach()] + [p.grad.clone() for p in policy.encoder.parameters()]
    for a, b in zip(out[False], out[True]):
        torch.testing.assert_close(b, a, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("hw", [(32, 32), (40, 64)])
@pytest.mark.parametrize("rgb", [False, True])
def test_acting_encoder_gemms_equal_reference(hw, rgb):
    """Acting (no grad, a small CPU batch) runs every conv as a patch GEMM on the NHWC observation: the same
    features as the reference convs (and the learning path) to float32 rounding; a larger batch takes mkldnn."""
    from nav_common.agent.fast_conv import GEMM_MAX_BATCH

    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=hw, hidden=16, rgb=rgb))
    assert policy.encoder.acting_gemm
    for n in (8, GEMM_MAX_BATCH + 1):
        x = torch.rand(n, *hw, 4 if rgb else 1).permute(0, 3, 1, 2)  # NHWC memory, as Policy.forward passes it
        with torch.no_grad():
            fast, ref = policy.set_fast(True).encoder(x), policy.set_fast(False).encoder(x)
        torch.testing.assert_close(fast, ref, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("rnn", ["gru", "lstm"])
def test_fast_update_equals_reference_update(rnn):
    """A full ppo_update (4 epochs x 2 minibatches, a padded column, episode resets) on fixed data: the optimised
    and the reference path give the same metrics to 1e-5 and the same weights to WEIGHT_TOL. LSTM keeps the
    segmented RNN, so there the padded-mask trick is what differs."""
    torch.manual_seed(0)
    base = Policy(PolicyConfig(depth=HW, hidden=32, rnn=rnn))
    assert base.encoder.last_as_linear  # 40x40 ends on a 3x3 map, as the 32x32 benchmark does
    batch = _pad_env(collect(base, T=20, N=4, done_p=0.15), env=3, length=7, seed=2)
    cfg = PPOConfig(epochs=4, num_minibatches=2, lr=1e-3, normalize_advantages=True)
    runs = {}
    for reference in (True, False):
        policy = copy.deepcopy(base)
        opt = make_optimizer(policy, cfg.lr, reference=reference)
        m = ppo_update(policy, opt, batch, cfg, torch.Generator().manual_seed(0), reference=reference)
        runs[reference] = (m, [p.detach().clone() for p in policy.parameters()])
        assert policy.fast is True  # the switch is restored
    (m_ref, w_ref), (m_new, w_new) = runs[True], runs[False]
    assert set(m_ref) == set(m_new)
    for k in m_ref:
        assert abs(m_ref[k] - m_new[k]) <= LOSS_TOL, (k, m_ref[k], m_new[k])
    assert m_new["first_ratio_max_abs_dev"] < 1e-5
    moved = max(float((a - b.detach()).abs().max()) for a, b in zip(w_ref, base.parameters()))
    assert moved > 100 * WEIGHT_TOL  # the update did move the weights
    for a, b in zip(w_ref, w_new):
        torch.testing.assert_close(b, a, atol=WEIGHT_TOL, rtol=0)


def test_optimizer_state_loads_onto_this_optimizers_kernel():
    """A state saved by another kernel (the foreach one, as checkpoints before the fused kernel were) resumes onto
    the fused one with its moments and step count, and the next steps match a foreach optimizer's to rounding."""
    torch.manual_seed(0)
    base = Policy(PolicyConfig(depth=HW, hidden=16))
    old = copy.deepcopy(base)
    old_opt = torch.optim.Adam(old.parameters(), lr=1e-3, eps=1e-5, foreach=True)

    def step(policy, opt, seed):
        g = torch.Generator().manual_seed(seed)
        for p in policy.parameters():
            p.grad = torch.randn(p.shape, generator=g)
        opt.step()

    for s in range(3):
        step(old, old_opt, s)
    new = copy.deepcopy(old)
    new_opt = make_optimizer(new, 1e-3)
    assert new_opt.param_groups[0]["fused"] is True
    load_optimizer_state(new_opt, copy.deepcopy(old_opt.state_dict()))  # as from a file: no shared moments
    assert new_opt.param_groups[0]["fused"] is True and not new_opt.param_groups[0]["foreach"]
    assert float(new_opt.state[next(new.parameters())]["step"]) == 3
    for s in range(3, 5):
        step(old, old_opt, s)
        step(new, new_opt, s)
    for a, b in zip(old.parameters(), new.parameters()):
        torch.testing.assert_close(b, a, atol=1e-6, rtol=0)
