"""PPO update for the recurrent policy, DD-PPO style (habitat-lab's PPO with CleanRL's readability).

One update = GAE over the whole [T, N] rollout, then `epochs` passes over minibatches that split the batch BY
ENVIRONMENT: each minibatch holds whole columns, so the RNN is re-run from the stored initial hidden state over
the whole sequence with the same masks, exactly as the actors ran it (one forward code path). Hence the very
first minibatch of the first epoch must reproduce the actors' log-probs: ratio == 1 up to float error, reported
as `first_ratio_max_abs_dev` (a cheap end-to-end check that actors and learner agree on weights, observations,
masks and hidden states).

Padding: `valid` [T, N] marks envs that delivered fewer than T steps (straggler preemption) - each column is a
prefix of valid steps followed by padding. Padded steps are excluded from every mean (torch.where, so even
non-finite garbage in padded loss terms cannot leak in), their advantages are 0, and the env's bootstrap_value
is taken as the value after its last valid step. Padding must come after the valid steps so that, the RNN being
causal, it cannot change any valid step's output. Pad observations with finite values (zeros): the encoder still
runs on them.
"""
from __future__ import annotations


import torch
import torch.nn as nn

from nav_common.agent.device import of as device_of
from nav_common.agent.rollout import RolloutBatch
from nav_learner.returns import gae
from nav_learner.algo_config import PPOConfig  # its home before; importers still find it here


def make_optimizer(policy: nn.Module, lr: float = 2.5e-4, eps: float = 1e-5,
                   reference: bool = False) -> torch.optim.Optimizer:
    """Adam; torch's fused kernel (one pass over all ~20 parameter tensors a step; CPU and CUDA, else the
    multi-tensor foreach kernels) unless `reference` (the per-parameter loop, torch's CPU default): the same update
    rule. One step of the benchmark policy (533K parameters, one thread): 4.8 ms loop, 3.8 ms foreach, 0.7 ms fused."""
    params = list(policy.parameters())
    if reference:
        return torch.optim.Adam(params, lr=lr, eps=eps, foreach=False)
    if all(p.device.type in ("cpu", "cuda") for p in params):
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    return torch.optim.Adam(params, lr=lr, eps=eps, foreach=True)


def load_optimizer_state(optimizer: torch.optim.Optimizer, state: dict) -> None:
    """optimizer.load_state_dict(state), keeping this optimizer's kernel (fused / foreach are speed, not state:
    torch would take them from the saved groups, so a checkpoint written before the kernel changed would resume
    onto the old one). The fused kernel wants its step counters on the parameters' device, as float32."""
    kernels = [(g.get("fused"), g.get("foreach")) for g in optimizer.param_groups]
    optimizer.load_state_dict(state)
    for group, (fused, foreach) in zip(optimizer.param_groups, kernels):
        group["fused"], group["foreach"] = fused, foreach
        for p in group["params"] if fused else ():
            st = optimizer.state.get(p, {})
            if torch.is_tensor(st.get("step")):
                st["step"] = st["step"].to(device=p.device, dtype=torch.float32)


def masked_mean(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    return torch.where(valid, x, torch.zeros_like(x)).sum() / valid.sum().clamp(min=1)


def minibatch_env_indices(num_envs: int, num_minibatches: int, generator: torch.Generator | None = None):
    """A random partition of env columns into min(num_minibatches, num_envs) near-equal groups."""
    perm = torch.randperm(num_envs, generator=generator)
    return list(perm.chunk(min(num_minibatches, num_envs)))


def ppo_loss(policy: nn.Module, mb: RolloutBatch, advantages: torch.Tensor, returns: torch.Tensor,
             cfg: PPOConfig, reference: bool = False, amp: bool = False):
    """Clipped-surrogate PPO loss on one minibatch of whole env sequences [T, n]. `amp`: the forward under
    bfloat16 autocast (the RNN stays float32, fast_rnn.py); PPO's first ratio then deviates by bf16 rounding.
    Returns (loss scalar, dict of detached scalar tensors)."""
    valid = mb.valid_mask()
    masks = mb.masks
    if not reference and mb.valid is not None:
        # Padded steps come after each column's valid prefix and the RNN is causal, so their mask cannot change a
        # valid output: 1 there keeps the reference RNN path from cutting the sequence at every padded step.
        masks = torch.where(valid, masks, torch.ones_like(masks))
    # Zero the padded per-step targets first: a masked-out inf there would still turn gradients into 0*inf=NaN.
    zero = torch.zeros_like(mb.old_log_probs)
    old_log_probs = torch.where(valid, mb.old_log_probs, zero)
    old_values = torch.where(valid, mb.old_values, zero)
    advantages = torch.where(valid, advantages, zero)
    returns = torch.where(valid, returns, zero)

    with torch.autocast(mb.actions.device.type, dtype=torch.bfloat16, enabled=amp):
        logits, values, _ = policy(mb.obs, mb.prev_actions, masks, mb.hidden)
    logits, values = logits.float(), values.float()  # the loss in float32 whatever the forward ran in
    logp_all = torch.log_softmax(logits, dim=-1)
    new_log_probs = logp_all.gather(-1, mb.actions.long().unsqueeze(-1)).squeeze(-1)
    entropy = -(logp_all.exp() * logp_all).sum(-1)

    logratio = new_log_probs - old_log_probs
    ratio = logratio.exp()
    pg_loss1 = -advantages * ratio
    pg_loss2 = -advantages * torch.clamp(ratio, 1 - cfg.clip, 1 + cfg.clip)
    policy_loss = masked_mean(torch.max(pg_loss1, pg_loss2), valid)

    if cfg.clipped_value_loss:  # habitat / CleanRL: don't let V move more than `clip` from the actor's value
        v_clipped = old_values + torch.clamp(values - old_values, -cfg.clip, cfg.clip)
        v_loss = torch.max((values - returns) ** 2, (v_clipped - returns) ** 2)
    else:
        v_loss = (values - returns) ** 2
    value_loss = 0.5 * masked_mean(v_loss, valid)
    entropy_mean = masked_mean(entropy, valid)

    loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy_mean
    with torch.no_grad():
        dev = torch.where(valid, (ratio - 1).abs(), torch.zeros_like(ratio))
        metrics = {
            "policy_loss": policy_loss.detach(),
            "value_loss": value_loss.detach(),
            "entropy": entropy_mean.detach(),
            "approx_kl": masked_mean((ratio - 1) - logratio, valid),  # k3 estimator, >= 0
            "clip_fraction": masked_mean(((ratio - 1).abs() > cfg.clip).float(), valid),
            "ratio_max_abs_dev": dev.max() if dev.numel() else torch.zeros(()),
        }
    return loss, metrics


def explained_variance(y_pred: torch.Tensor, y_true: torch.Tensor, valid: torch.Tensor) -> float:
    """1 - Var[y_true - y_pred] / Var[y_true] over valid entries (1 = perfect critic, 0 = constant)."""
    yp, yt = y_pred[valid].float(), y_true[valid].float()
    if yt.numel() == 0:
        return float("nan")
    var_y = yt.var(unbiased=False)
    if var_y == 0:
        return float("nan")
    return float(1 - (yt - yp).var(unbiased=False) / var_y)


@torch.no_grad()
def advantages_and_returns(batch: RolloutBatch, cfg: PPOConfig, dp=None) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE advantages (normalised if cfg.normalize_advantages) and value targets [T, N] for one rollout.
    Returns are computed before any normalisation, so the value target never depends on that switch.
    `dp` (data parallel, see _update): the normalisation's mean and std are over all ranks' valid steps."""
    valid = batch.valid_mask()
    truncation_values = batch.truncation_values if cfg.bootstrap_truncation else None  # None: cut = terminal
    advantages, returns = gae(batch.rewards, batch.old_values, batch.dones, batch.truncated, batch.bootstrap_value,
                              truncation_values, cfg.gamma, cfg.gae_lambda, valid)
    if cfg.normalize_advantages:
        a = advantages[valid]
        if dp is None:
            mean, std = a.mean(), a.std(unbiased=False) if a.numel() > 1 else torch.ones(())
        else:
            mean, std = dp.moments(a)
        advantages = torch.where(valid, (advantages - mean) / (std + 1e-5), torch.zeros_like(advantages))
    return advantages, returns


def ppo_update(policy: nn.Module, optimizer: torch.optim.Optimizer, batch: RolloutBatch, cfg: PPOConfig,
               generator: torch.Generator | None = None, reference: bool = False,
               amp: bool = False, dp=None) -> dict[str, float]:
    """epochs x minibatches PPO steps on one rollout; returns metrics averaged over the gradient steps plus
    explained_variance (of the actors' values), first_ratio_max_abs_dev and num_valid.

    `reference=True` switches every speed-up of the update off (the policy's fast RNN / conv paths, the
    padded-mask trick, the batched metrics; pass an optimizer from make_optimizer(reference=True) too): the
    same algorithm, what bench/e2e.py's t_train_reference times and tests/agent/test_fast_update.py compares to.
    The batch is moved to the policy's device (once per update; a no-op on CPU); `amp`: see ppo_loss;
    `dp`: one rank's part of a data-parallel update (see _update; nav_learner.ranks.dp_ppo_update)."""
    if getattr(policy, "critic", None) is None:
        raise ValueError("ppo_update needs a policy with a critic (PolicyConfig(critic=True))")
    was_fast = getattr(policy, "fast", None)
    if was_fast is not None:
        policy.set_fast(not reference)
    try:
        return _update(policy, optimizer, batch.to(device_of(policy)), cfg, generator, reference, amp, dp)
    finally:
        if was_fast is not None:
            policy.set_fast(was_fast)


def _update(policy, optimizer, batch, cfg, generator, reference, amp, dp):
    """The update loop. `dp` None: one process. Otherwise (nav_learner.ranks.DataParallel) this is one rank's part
    of the update this loop would make on the union of all ranks' columns (in rank order), with the same
    generator: dp.moments normalises the advantages over all ranks, the minibatches partition the GLOBAL columns
    (dp.local: this rank's columns of one, maybe none), and dp.all_reduce turns this rank's gradient and metrics
    into the whole minibatch's (so clipping and Adam see the same gradient on every rank)."""
    valid = batch.valid_mask()
    advantages, returns = advantages_and_returns(batch, cfg, dp)
    num_envs = batch.num_envs if dp is None else dp.num_envs

    sums: dict[str, float] = {}
    steps: list[dict[str, torch.Tensor]] = []
    n_steps = 0
    first_dev = None
    params = [p for p in policy.parameters() if p.requires_grad]
    for _epoch in range(cfg.epochs):
        for idx in minibatch_env_indices(num_envs, cfg.num_minibatches, generator):
            if dp is not None:
                idx = dp.local(idx)  # this rank's columns of the global minibatch
            idx = idx.to(batch.actions.device)
            optimizer.zero_grad(set_to_none=True)
            m = None
            if len(idx):  # (only a data-parallel rank can hold no column of a minibatch)
                mb = batch.select_envs(idx)
                loss, m = ppo_loss(policy, mb, advantages[:, idx], returns[:, idx], cfg, reference, amp)
                loss.backward()
            if dp is not None:  # the whole minibatch's gradient (in .grad) and metrics, over all ranks
                m = dp.all_reduce(params, m, valid[:, idx].sum())
            # clip_grad_norm_ returns the norm BEFORE clipping: the number worth logging.
            m["grad_norm"] = nn.utils.clip_grad_norm_(params, cfg.max_grad_norm,
                                                      foreach=None if reference else True)
            optimizer.step()
            if reference:  # one host sync per metric per step (a GPU waits for each)
                if first_dev is None:
                    first_dev = float(m["ratio_max_abs_dev"])
                for k, v in m.items():
                    if k != "ratio_max_abs_dev":
                        sums[k] = sums.get(k, 0.0) + float(v)
            else:
                steps.append(m)
            n_steps += 1
    if steps:  # one stack and one transfer for all steps' metrics
        keys = list(steps[0])
        table = torch.stack([torch.stack([s[k].float().reshape(()) for k in keys]) for s in steps]).double()
        total, first = table.sum(0).tolist(), table[0].tolist()
        first_dev = first[keys.index("ratio_max_abs_dev")]
        sums = {k: v for k, v in zip(keys, total) if k != "ratio_max_abs_dev"}

    out = {k: v / max(n_steps, 1) for k, v in sums.items()}
    out["explained_variance"] = explained_variance(batch.old_values, returns, valid)  # (dp: this rank's columns)
    out["first_ratio_max_abs_dev"] = first_dev if first_dev is not None else float("nan")
    out["num_valid"] = float(valid.sum()) if dp is None else dp.sum(valid.sum())
    return out
