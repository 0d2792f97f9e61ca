"""GAE bootstrapping semantics and the PPO update: ratio 1 at start, learning signal, padding, env-wise minibatches."""
import copy

import pytest
import torch

from nav_common.agent.policy import Policy, PolicyConfig
from nav_common.agent.rollout import RolloutBatch
from nav_learner.ppo import (PPOConfig, advantages_and_returns, make_optimizer, minibatch_env_indices, ppo_loss,
                             ppo_update)
from nav_learner.returns import gae

torch.set_num_threads(1)

HW = (40, 40)


# ---- GAE ------------------------------------------------------------------------------------------------------
def test_gae_lambda1_is_monte_carlo():
    g = torch.Generator().manual_seed(0)
    T, N, gamma = 6, 2, 0.9
    rewards, values = torch.randn(T, N, generator=g), torch.randn(T, N, generator=g)
    dones = torch.zeros(T, N, dtype=torch.bool)
    dones[2, 1] = True  # env 1: terminal after step 2
    boot = torch.tensor([1.5, -0.7])
    adv, ret = gae(rewards, values, dones, torch.zeros_like(dones), boot, gamma=gamma, lam=1.0)
    expected = torch.zeros(T, N)
    for n in range(N):
        for t in range(T):
            end = T if n == 0 or t > 2 else 3  # first step after t's episode end (exclusive)
            total = sum(gamma ** (k - t) * float(rewards[k, n]) for k in range(t, end))
            if end == T:  # rollout ran out mid-episode: bootstrap
                total += gamma ** (T - t) * float(boot[n])
            expected[t, n] = total
    torch.testing.assert_close(ret, expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(adv, expected - values, atol=1e-5, rtol=0)


def _hand_example():
    rewards = torch.ones(3, 2)
    values = torch.full((3, 2), 0.5)
    dones = torch.zeros(3, 2, dtype=torch.bool)
    truncated = torch.zeros(3, 2, dtype=torch.bool)
    dones[1, 0] = True  # env 0: true terminal after step 1
    dones[1, 1] = truncated[1, 1] = True  # env 1: time-limit cut after step 1
    trunc_values = torch.zeros(3, 2)
    trunc_values[1, 1] = 4.0  # V(final obs of env 1's cut episode)
    boot = torch.tensor([2.0, 2.0])
    return rewards, values, dones, truncated, trunc_values, boot


def test_gae_terminal_vs_truncation_bootstrap():
    rewards, values, dones, truncated, tv, boot = _hand_example()
    # lambda = 1, gamma = 0.5, by hand:
    #   env 0: R2 = 1 + .5*2 = 2; R1 = 1 (terminal); R0 = 1 + .5*1 = 1.5
    #   env 1: R2 = 2;            R1 = 1 + .5*4 = 3; R0 = 1 + .5*3 = 2.5
    _, ret = gae(rewards, values, dones, truncated, boot, tv, gamma=0.5, lam=1.0)
    torch.testing.assert_close(ret, torch.tensor([[1.5, 2.5], [1.0, 3.0], [2.0, 2.0]]))
    # lambda = 0: R0 = 1 + .5*V1 = 1.25 in both envs (the cut is after step 1, not step 0)
    _, ret0 = gae(rewards, values, dones, truncated, boot, tv, gamma=0.5, lam=0.0)
    torch.testing.assert_close(ret0, torch.tensor([[1.25, 1.25], [1.0, 3.0], [2.0, 2.0]]))
    # lambda = 0.5, env 0: deltas .75, .5, 1.5 -> A2 = 1.5, A1 = .5 (cut), A0 = .75 + .25*.5 = .875
    adv, _ = gae(rewards, values, dones, truncated, boot, tv, gamma=0.5, lam=0.5)
    torch.testing.assert_close(adv[:, 0], torch.tensor([0.875, 0.5, 1.5]))
    # `dones` need not include truncated steps: truncation wins either way.
    d2 = dones.clone()
    d2[1, 1] = False
    _, ret2 = gae(rewards, values, d2, truncated, boot, tv, gamma=0.5, lam=1.0)
    torch.testing.assert_close(ret2, ret)
    # Without truncation values a cut bootstraps 0, like a terminal (habitat-lab's behaviour).
    _, ret3 = gae(rewards, values, dones, truncated, boot, None, gamma=0.5, lam=1.0)
    torch.testing.assert_close(ret3[:, 1], ret3[:, 0])


def _hand_batch() -> RolloutBatch:
    rewards, values, dones, truncated, tv, boot = _hand_example()
    z = torch.zeros(3, 2)
    return RolloutBatch(obs={}, prev_actions=z.long(), masks=torch.ones(3, 2), actions=z.long(), old_log_probs=z,
                        old_values=values, rewards=rewards, dones=dones, truncated=truncated, bootstrap_value=boot,
                        hidden=torch.zeros(1, 2, 1), truncation_values=tv)


def test_bootstrap_truncation_switch_differs_exactly_by_the_cut_value():
    """habitat's choice (a cut is terminal) vs the default (bootstrap V(final obs) = 4 at env 1's cut after step 1):
    only env 1's cut episode changes, by gamma * V_f * (gamma * lam)^(1 - t) at its steps t = 0, 1."""
    gamma, lam, v_final = 0.5, 0.5, 4.0
    assert PPOConfig().bootstrap_truncation is True
    sound = PPOConfig(gamma=gamma, gae_lambda=lam)
    habitat = PPOConfig(gamma=gamma, gae_lambda=lam, bootstrap_truncation=False)
    adv_s, ret_s = advantages_and_returns(_hand_batch(), sound)
    adv_h, ret_h = advantages_and_returns(_hand_batch(), habitat)
    diff = torch.zeros(3, 2)
    diff[1, 1] = gamma * v_final  # 2.0
    diff[0, 1] = gamma * lam * gamma * v_final  # 0.5
    torch.testing.assert_close(adv_s - adv_h, diff)
    torch.testing.assert_close(ret_s - ret_h, diff)
    # By hand, habitat's: env 1 is then env 0's terminal case, step for step.
    torch.testing.assert_close(adv_h[:, 1], adv_h[:, 0])
    torch.testing.assert_close(adv_h[:, 0], torch.tensor([0.875, 0.5, 1.5]))


def test_normalize_advantages_is_off_by_default_like_ddppo():
    assert PPOConfig().normalize_advantages is False  # habitat-lab ddppo_pointnav.yaml: use_normalized_advantage
    raw, ret = advantages_and_returns(_hand_batch(), PPOConfig())
    norm, ret_n = advantages_and_returns(_hand_batch(), PPOConfig(normalize_advantages=True))
    torch.testing.assert_close(ret_n, ret)  # value targets never depend on the switch
    assert abs(float(norm.mean())) < 1e-6 and abs(float(norm.std(unbiased=False)) - 1) < 1e-3
    torch.testing.assert_close(norm, (raw - raw.mean()) / (raw.std(unbiased=False) + 1e-5))


def test_gae_rejects_non_prefix_valid():
    valid = torch.tensor([[True], [False], [True]])
    z = torch.zeros(3, 1)
    with pytest.raises(ValueError, match="prefix"):
        gae(z, z, z.bool(), z.bool(), torch.zeros(1), valid=valid)


# ---- PPO ------------------------------------------------------------------------------------------------------
def make_policy(seed=0):
    torch.manual_seed(seed)
    return Policy(PolicyConfig(depth=HW, hidden=32, rnn="gru"))


def collect(policy, T=16, N=4, seed=0, done_p=0.1):
    """A synthetic rollout through the real acting path: random observations, reward 1 for action 1."""
    g = torch.Generator().manual_seed(seed)
    hidden = torch.randn(policy.num_recurrent_layers, N, 32, generator=g) * 0.5  # carried over from before
    h0 = hidden.clone()
    prev = torch.randint(0, 4, (N,), generator=g)
    masks = torch.ones(N)
    masks[0] = 0
    keys = ["obs_depth", "obs_pg", "prev", "masks", "actions", "logp", "values", "rewards", "dones", "trunc"]
    rec = {k: [] for k in keys}
    for _ in range(T):
        obs = {"depth": torch.rand(N, *HW, 1, generator=g), "pointgoal": torch.randn(N, 2, generator=g)}
        a, logp, v, hidden_next = policy.act(obs, prev, masks, hidden, generator=g)
        done = torch.rand(N, generator=g) < done_p
        trunc = done & (torch.rand(N, generator=g) < 0.5)
        for k, x in zip(keys, [obs["depth"], obs["pointgoal"], prev, masks, a, logp, v, (a == 1).float(), done,
                               trunc]):
            rec[k].append(x)
        prev, masks, hidden = a, (~done).float(), hidden_next
    obs = {"depth": torch.rand(N, *HW, 1, generator=g), "pointgoal": torch.randn(N, 2, generator=g)}
    _, _, boot, _ = policy.act(obs, prev, masks, hidden)
    s = {k: torch.stack(v) for k, v in rec.items()}
    return RolloutBatch(obs={"depth": s["obs_depth"], "pointgoal": s["obs_pg"]}, prev_actions=s["prev"],
                        masks=s["masks"], actions=s["actions"], old_log_probs=s["logp"], old_values=s["values"],
                        rewards=s["rewards"], dones=s["dones"], truncated=s["trunc"], bootstrap_value=boot,
                        hidden=h0, truncation_values=torch.randn(T, N, generator=g))


def test_first_minibatch_ratio_is_one():
    policy = make_policy()
    batch = collect(policy, T=32, N=4, done_p=0.15)
    assert (batch.masks[1:] == 0).any()  # the sequence re-run crosses episode resets
    opt = make_optimizer(policy)
    m = ppo_update(policy, opt, batch, PPOConfig(), generator=torch.Generator().manual_seed(0))
    assert m["first_ratio_max_abs_dev"] < 1e-6
    for k in ["policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance",
              "grad_norm"]:
        assert k in m and m[k] == m[k], k  # present and not NaN


def test_repeated_updates_improve_positive_advantage_actions():
    policy = make_policy()
    batch = collect(policy, T=32, N=8)
    cfg = PPOConfig(epochs=2, num_minibatches=2, lr=1e-3)
    adv, _ = gae(batch.rewards, batch.old_values, batch.dones, batch.truncated, batch.bootstrap_value,
                 batch.truncation_values, cfg.gamma, cfg.gae_lambda)
    pos = adv > adv.mean()

    def mean_logp_pos():
        with torch.no_grad():
            logits, _, _ = policy(batch.obs, batch.prev_actions, batch.masks, batch.hidden)
        lp = torch.log_softmax(logits, -1).gather(-1, batch.actions[..., None])[..., 0]
        return float(lp[pos].mean())

    opt = make_optimizer(policy, lr=cfg.lr)
    g = torch.Generator().manual_seed(0)
    before = mean_logp_pos()
    losses = [ppo_update(policy, opt, batch, cfg, generator=g)["policy_loss"] for _ in range(8)]
    assert mean_logp_pos() > before + 0.02
    assert losses[-1] < losses[0] - 0.01


def _pad_env(batch, env, length, seed):
    """Mark steps >= length of `env` as padding and fill them with garbage (which must not matter)."""
    b = copy.deepcopy(batch)
    g = torch.Generator().manual_seed(seed)
    T, N = b.num_steps, b.num_envs
    valid = torch.ones(T, N, dtype=torch.bool)
    valid[length:, env] = False
    b.valid = valid
    b.bootstrap_value[env] = batch.old_values[length, env]  # V(obs after the env's last valid step)
    sl = (slice(length, None), env)
    b.obs["depth"][sl] = torch.rand(b.obs["depth"][sl].shape, generator=g)
    b.obs["pointgoal"][sl] = torch.randn(b.obs["pointgoal"][sl].shape, generator=g) * 100
    b.actions[sl] = torch.randint(0, 4, (T - length,), generator=g)
    b.prev_actions[sl] = torch.randint(0, 4, (T - length,), generator=g)
    for name in ["old_log_probs", "old_values", "rewards", "truncation_values"]:
        getattr(b, name)[sl] = torch.randn(T - length, generator=g) * 100
    b.dones[sl] = torch.rand(T - length, generator=g) < 0.5
    b.masks[sl] = (torch.rand(T - length, generator=g) < 0.5).float()
    return b


def _cut(batch, envs, length, bootstrap):
    """The unpadded reference: columns `envs`, first `length` steps only."""
    idx = torch.tensor(envs)
    b = batch.select_envs(idx)
    b.obs = {k: v[:length] for k, v in b.obs.items()}
    for name in ["prev_actions", "masks", "actions", "old_log_probs", "old_values", "rewards", "dones",
                 "truncated", "truncation_values"]:
        setattr(b, name, getattr(b, name)[:length])
    b.bootstrap_value = bootstrap
    return b


def _advantages(b, cfg):
    return gae(b.rewards, b.old_values, b.dones, b.truncated, b.bootstrap_value, b.truncation_values,
               cfg.gamma, cfg.gae_lambda, b.valid)


def test_padded_envs_equal_unpadded():
    policy = make_policy()
    T, N, L = 16, 3, 6
    full = collect(policy, T=T, N=N)
    padded = _pad_env(full, env=2, length=L, seed=1)
    cfg = PPOConfig(normalize_advantages=False)

    # Advantages: the padded column equals the same env cut to L steps, bootstrapped at its end.
    ref_a = _cut(full, [0, 1], T, full.bootstrap_value[:2])
    ref_b = _cut(full, [2], L, full.old_values[L, 2:3])
    adv_p, ret_p = _advantages(padded, cfg)
    adv_a, ret_a = _advantages(ref_a, cfg)
    adv_b, ret_b = _advantages(ref_b, cfg)
    torch.testing.assert_close(adv_p[:, :2], adv_a)
    torch.testing.assert_close(adv_p[:L, 2:], adv_b)
    assert (adv_p[L:, 2] == 0).all()

    # Loss gradient: the masked mean over T*2 + L valid steps is the count-weighted mix of the two references.
    def grads(b, adv, ret):
        policy.zero_grad()
        loss, _ = ppo_loss(policy, b, adv, ret, cfg)
        loss.backward()
        return [p.grad.clone() for p in policy.parameters()], float(loss.detach())

    g_p, l_p = grads(padded, adv_p, ret_p)
    g_a, l_a = grads(ref_a, adv_a, ret_a)
    g_b, l_b = grads(ref_b, adv_b, ret_b)
    wa, wb = 2 * T / (2 * T + L), L / (2 * T + L)
    assert abs(l_p - (wa * l_a + wb * l_b)) < 1e-5
    for gp, ga, gb in zip(g_p, g_a, g_b):
        torch.testing.assert_close(gp, wa * ga + wb * gb, atol=1e-6, rtol=1e-4)


def test_padding_garbage_does_not_matter():
    """A full ppo_update (normalized advantages, clipping, 2x2 minibatches) ignores what the padding holds."""
    base = make_policy()
    full = collect(base, T=16, N=4)
    results = []
    for seed in [1, 2]:
        policy = copy.deepcopy(base)
        b = _pad_env(full, env=1, length=5, seed=seed)
        m = ppo_update(policy, make_optimizer(policy), b, PPOConfig(normalize_advantages=True),
                       generator=torch.Generator().manual_seed(0))
        results.append((m, [p.detach().clone() for p in policy.parameters()]))
    (m1, p1), (m2, p2) = results
    assert m1["first_ratio_max_abs_dev"] < 1e-6 and m1["num_valid"] == 16 * 3 + 5
    for k in m1:
        assert abs(m1[k] - m2[k]) < 1e-6, k
    for a, b in zip(p1, p2):
        torch.testing.assert_close(a, b, atol=1e-7, rtol=0)


def test_minibatches_keep_env_columns_whole():
    parts = minibatch_env_indices(7, 2, torch.Generator().manual_seed(0))
    assert len(parts) == 2 and sorted(torch.cat(parts).tolist()) == list(range(7))
    assert len(minibatch_env_indices(1, 2)) == 1  # clamped when fewer envs than minibatches

    policy = make_policy()
    batch = collect(policy, T=12, N=6)
    seen = []
    real_forward = policy.forward

    def spy(obs, prev_actions, masks, hidden):
        seen.append((obs["depth"].clone(), masks.clone(), hidden.clone()))
        return real_forward(obs, prev_actions, masks, hidden)

    policy.forward = spy  # nn.Module.__call__ looks forward up on the instance
    cfg = PPOConfig(epochs=2, num_minibatches=3)
    ppo_update(policy, make_optimizer(policy), batch, cfg, generator=torch.Generator().manual_seed(0))
    assert len(seen) == cfg.epochs * cfg.num_minibatches
    cols = {}
    for i, (depth, masks, hidden) in enumerate(seen):
        assert depth.shape[0] == batch.num_steps  # whole sequences
        for j in range(depth.shape[1]):  # each column is one original env column, all T steps
            match = [n for n in range(batch.num_envs) if torch.equal(depth[:, j], batch.obs["depth"][:, n])]
            assert len(match) == 1
            n = match[0]
            assert torch.equal(masks[:, j], batch.masks[:, n]) and torch.equal(hidden[:, j], batch.hidden[:, n])
            cols.setdefault(i // cfg.num_minibatches, []).append(n)
    for epoch_cols in cols.values():  # every epoch visits every env exactly once
        assert sorted(epoch_cols) == list(range(batch.num_envs))
