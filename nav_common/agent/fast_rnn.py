"""A masked GRU layer with a hand-written backward: the same function as nn.GRU run step by step with
`h = cell(x[t], h * masks[t])`, without cutting the sequence at episode starts.

Why: Policy._run_rnn (the reference path) splits time at every step where any env starts an episode and calls
the fused nn.GRU per segment. On CPU, early in training almost every step starts an episode somewhere (~95 % of
the steps of an 8-env minibatch in the 32x32 benchmark), so it becomes T separate GRU calls, each with its own
input projection, and autograd records ~20 small ops per step. Here the input projection is one matmul over all
T x N steps, the loop holds only the recurrent matmul and the gates, and the backward is one loop of fused
elementwise formulas plus three big matmuls for the weight gradients (instead of T small ones). The loops take
their per-step views from one `unbind` per buffer: indexing (`gi[t, :, :2]`, ~15 a step) cost as much as the
arithmetic (64 steps x 8 envs, H 128, one thread, thread CPU: forward + backward 30 -> 16-22 ms, the no-grad
forward 12.8 -> 8.8 ms, at load ~2.5; a one-step call, as when acting, is unchanged at 277 us).

Weights are nn.GRU's own (weight_ih_l{k}, weight_hh_l{k}, bias_ih_l{k}, bias_hh_l{k}; gate order r, z, n):
    r = sigmoid(W_ir x + b_ir + W_hr h + b_hr)      z = sigmoid(W_iz x + b_iz + W_hz h + b_hz)
    n = tanh(W_in x + b_in + r * (W_hn h + b_hn))   h' = (1 - z) * n + z * h
(torch.nn.GRU's documentation), so checkpoints and the wire are unchanged. Results equal the reference to float32
rounding (different summation order), which tests/agent/test_fast_update.py checks.
"""
from __future__ import annotations

import torch


def _forward(x, h0, masks, w_ih, w_hh, b_ih, b_hh, need_grad: bool):
    """x [T,N,D], h0 [N,H], masks [T,N] (float 0/1) -> (out [T,N,H], h_T [N,H], what backward needs or None).
    Buffers are written in place (out=): 6 ops a step besides the recurrent matmul."""
    T, N, _ = x.shape
    H = h0.shape[-1]
    gi = torch.addmm(b_ih, x.reshape(T * N, -1), w_ih.t()).view(T, N, 3, H)
    w_hh_t = w_hh.t()
    out = x.new_empty(T, N, H)
    hp = x.new_empty(T, N, H)  # h_prev * mask: the state each step really started from
    gh = x.new_empty(T, N, 3, H)  # W_hh hp + b_hh
    rz = x.new_empty(T, N, 2, H)  # r, z after the sigmoid
    n = x.new_empty(T, N, H)
    # Every per-step view made once (unbind: one call for all T) instead of ~15 indexings a step in the loop.
    steps = zip(hp.unbind(0), gh.view(T, N, 3 * H).unbind(0), gi[:, :, :2].unbind(0), gh[:, :, :2].unbind(0),
                rz.unbind(0), gi[:, :, 2].unbind(0), rz[:, :, 0].unbind(0), gh[:, :, 2].unbind(0), n.unbind(0),
                rz[:, :, 1].unbind(0), out.unbind(0), masks.unsqueeze(-1).unbind(0))
    h = h0
    for hp_t, gh_t, gi_rz, gh_rz, rz_t, gi_n, r_t, gh_n, n_t, z_t, out_t, m_t in steps:
        torch.mul(h, m_t, out=hp_t)
        torch.addmm(b_hh, hp_t, w_hh_t, out=gh_t)
        torch.sigmoid(gi_rz + gh_rz, out=rz_t)
        torch.tanh(torch.addcmul(gi_n, r_t, gh_n), out=n_t)
        h = torch.lerp(n_t, hp_t, z_t, out=out_t)  # (1 - z) * n + z * hp
    if not need_grad:
        return out, h.clone(), None
    # Local derivatives of all steps at once, so the backward loop only carries dh.
    r, z = rz[:, :, 0], rz[:, :, 1]
    dn = (1 - z) * (1 - n * n)  # dh -> n's pre-activation (through tanh)
    k_i = torch.stack([dn * gh[:, :, 2] * r * (1 - r), (hp - n) * z * (1 - z), dn], dim=2)  # dh -> d gi
    k_h = k_i.clone()
    k_h[:, :, 2] *= r  # dh -> d gh (n's recurrent part enters scaled by r)
    return out, h.clone(), (hp, z, k_i, k_h)


class _MaskedGRULayer(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, h0, masks, w_ih, w_hh, b_ih, b_hh):
        out, h, (hp, z, k_i, k_h) = _forward(x, h0, masks, w_ih, w_hh, b_ih, b_hh, True)
        ctx.save_for_backward(x, masks, w_ih, w_hh, hp, z, k_i, k_h)
        return out, h

    @staticmethod
    def backward(ctx, d_out, d_hT):
        x, masks, w_ih, w_hh, hp, z, k_i, k_h = ctx.saved_tensors
        T, N, _ = x.shape
        H = hp.shape[-1]
        dh_all = x.new_empty(T, N, H)  # total gradient w.r.t. the output h of step t
        d_gh = x.new_empty(T, N, 3, H)
        dh = d_hT if d_hT is not None else x.new_zeros(N, H)
        if d_out is None:
            raise RuntimeError("masked_gru: backward without a gradient for the outputs")
        steps = zip(d_out.unbind(0), dh_all.unbind(0), dh_all.unsqueeze(2).unbind(0), d_gh.unbind(0),
                    d_gh.view(T, N, 3 * H).unbind(0), k_h.unbind(0), z.unbind(0), masks.unsqueeze(-1).unbind(0))
        for d_out_t, dh_t, dh_t3, d_gh_t, d_gh_flat, k_h_t, z_t, m_t in reversed(list(steps)):
            dh = torch.add(dh, d_out_t, out=dh_t)
            torch.mul(dh_t3, k_h_t, out=d_gh_t)  # dh_t3: dh_t as [N, 1, H]
            dh = torch.addmm(dh * z_t, d_gh_flat, w_hh).mul_(m_t)
        d_gi = (dh_all.unsqueeze(2) * k_i).view(T * N, 3 * H)
        d_gh2 = d_gh.view(T * N, 3 * H)
        x2 = x.reshape(T * N, -1)
        dx = (d_gi @ w_ih).view_as(x) if ctx.needs_input_grad[0] else None
        return (dx, dh, None, d_gi.t() @ x2, d_gh2.t() @ hp.view(T * N, H), d_gi.sum(0), d_gh2.sum(0))


def masked_gru(rnn: torch.nn.GRU, x: torch.Tensor, hidden: torch.Tensor, masks: torch.Tensor):
    """x [T,N,D], hidden [L,N,H], masks [T,N] -> (out [T,N,H], hidden [L,N,H]); every layer's state is
    multiplied by masks[t] before step t, as Policy._run_rnn does at its segment starts."""
    # float32 whatever autocast says (habitat also keeps its RNN in float32 under AMP).
    x, hidden, masks = x.float(), hidden.float(), masks.float()
    grad = torch.is_grad_enabled() and (x.requires_grad or rnn.weight_hh_l0.requires_grad)
    finals = []
    for k in range(rnn.num_layers):
        w = [getattr(rnn, f"{n}_l{k}").float() for n in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
        if grad:
            x, h = _MaskedGRULayer.apply(x, hidden[k], masks, *w)
        else:  # acting / evaluation: no buffers for a backward
            x, h, _ = _forward(x, hidden[k], masks, *w, False)
        finals.append(h)
    return x, torch.stack(finals)
