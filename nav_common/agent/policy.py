"""The recurrent PointNav policy shared by PPO (actor + critic) and BC (actor only).

Shape follows DD-PPO's PointNavResNetNet, CPU-sized by default (PolicyConfig.preset("paper") is DD-PPO's own
sizes: ResNet-50 encoder, 2-layer LSTM, 512 wide):

    depth [H,W,1] (+ rgb [H,W,3]) -> visual encoder -> 256-d (ReLU), any H, W in [16, 256]
    pointgoal [rho, -phi]          -> [rho, cos(-phi), sin(-phi)] -> Linear 32
    previous action a              -> Embedding(num_actions + 1, 32) at index (a + 1) * mask  (0 = episode start)
    concat -> GRU / LSTM core -> Linear actor logits (+ Linear critic value for PPO)

There is ONE code path: `forward` takes [T, N, ...] tensors (T = 1 when acting, T = rollout length when
learning), so the probabilities PPO re-computes at update time are the ones the actor sampled from, up to float
rounding. The recurrent state is always one tensor [layers, N, H] (LSTM packs h and c as [2 * layers, N, H]) so
the wire format of "the RNN state at the start of a chunk" never depends on the cell type.

Weights travel as plain {name: np.ndarray} dicts (`export_weights` / `import_weights`): no pickle on the wire
or in checkpoints.
"""
from __future__ import annotations


import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from nav_common.agent import depth_codec
from nav_common.agent.fast_conv import GEMM_MAX_BATCH, as_linear, conv_nhwc, covers, gemm_ok
from nav_common.agent.fast_rnn import masked_gru
# the config lives apart so --help builds without torch; imported here by everything that builds a Policy
from nav_common.agent.policy_config import MAX_HW, MIN_HW, RESNET50_MIN_HW, PolicyConfig  # noqa: F401

def layer_init(layer: nn.Module, gain: float = np.sqrt(2), bias: float = 0.0) -> nn.Module:
    """Orthogonal init as in CleanRL / habitat: keeps activations well scaled at the start of training."""
    nn.init.orthogonal_(layer.weight, gain)
    if layer.bias is not None:
        nn.init.constant_(layer.bias, bias)
    return layer


def first_conv(n: int) -> tuple[int, int]:
    """(kernel, stride) of SimpleCNN's first conv along an image axis of n pixels.

    habitat's stack (8/4, 4/2, 3/1) needs n >= 36. Here the first stride is the largest <= 4 that still leaves
    the 4/2 and 3/1 convs at least one output pixel (n // 9, since the first conv outputs n // s - 1 >= 8 pixels),
    with kernel 2 * stride as habitat's 8/4: from 36 px up this IS habitat's stack; below it the first conv
    becomes 6/3, 4/2 or 2/1, so every size from 16 up works. Per axis, so non-square images work too."""
    s = min(4, max(1, n // 9))
    return 2 * s, s


class SimpleCNN(nn.Module):
    """habitat's SimpleCNN layout: 3 convs (8/4, 4/2, 3/1) then Linear -> ReLU (the last conv has 64 channels
    and a ReLU here, 32 and none in habitat); the first conv shrinks under 36 px (see first_conv). H, W >= 16."""

    def __init__(self, in_channels: int, hw: tuple[int, int], out_features: int):
        super().__init__()
        (kh, sh), (kw, sw) = first_conv(hw[0]), first_conv(hw[1])
        self.convs = nn.Sequential(
            layer_init(nn.Conv2d(in_channels, 32, (kh, kw), stride=(sh, sw))), nn.ReLU(),
            layer_init(nn.Conv2d(32, 64, 4, stride=2)), nn.ReLU(),
            layer_init(nn.Conv2d(64, 64, 3, stride=1)), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():  # flattened size for this resolution, and the map the last conv sees
            n_flat = self.convs(torch.zeros(1, in_channels, *hw)).shape[1]
            last_hw = tuple(self.convs[:4](torch.zeros(1, in_channels, *hw)).shape[2:])
        self.fc = layer_init(nn.Linear(n_flat, out_features))
        self.last_as_linear = covers(self.convs[4], last_hw)
        self.acting_gemm = gemm_ok([self.convs[0], self.convs[2], self.convs[4]])
        self.fast = True  # Policy.set_fast(False): the reference path (bench/e2e.py's t_train_reference)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.fast:
            return F.relu(self.fc(self.convs(x)))
        if (self.acting_gemm and not torch.is_grad_enabled() and x.device.type == "cpu"
                and x.shape[0] <= GEMM_MAX_BATCH):  # acting: see fast_conv.py
            h = x.permute(0, 2, 3, 1)  # the observation's own NHWC layout
            for conv in (self.convs[0], self.convs[2], self.convs[4]):
                h = F.relu(conv_nhwc(h, conv))
            return F.relu(self.fc(h.permute(0, 3, 1, 2).flatten(1)))  # flattened in (C, H, W) order, as below
        h = self.convs[:4](x.contiguous(memory_format=torch.channels_last))  # see fast_conv.py: measured
        h = as_linear(h, self.convs[4]) if self.last_as_linear else self.convs[4](h)
        return F.relu(self.fc(F.relu(h).flatten(1)))


class BasicBlock(nn.Module):
    """ResNet basic block with GroupNorm: BatchNorm statistics would differ between acting (batch of N
    single frames) and learning (T*N frames), breaking the 'same probabilities' guarantee."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.gn1 = nn.GroupNorm(cout // 2, cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, stride=1, padding=1, bias=False)
        self.gn2 = nn.GroupNorm(cout // 2, cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.GroupNorm(cout // 2, cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.gn1(self.conv1(x)))
        y = self.gn2(self.conv2(y))
        return F.relu(y + (x if self.down is None else self.down(x)))


class SmallResNet(nn.Module):
    """A ResNet-10-ish encoder (one block per stage, base 32 channels, total stride 16), then a 1x1 compression
    conv and Linear -> ReLU, in the spirit of DD-PPO's GroupNorm ResNet. Meant for GPU users."""

    def __init__(self, in_channels: int, hw: tuple[int, int], out_features: int, base: int = 32):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, base, 3, stride=2, padding=1, bias=False), nn.GroupNorm(base // 2, base), nn.ReLU(),
            BasicBlock(base, base, 1),
            BasicBlock(base, 2 * base, 2),
            BasicBlock(2 * base, 4 * base, 2),
            BasicBlock(4 * base, 8 * base, 2),
            nn.Conv2d(8 * base, 64, 1, bias=False), nn.GroupNorm(32, 64), nn.ReLU(),  # compression
            nn.Flatten(),
        )
        with torch.no_grad():
            n_flat = self.net(torch.zeros(1, in_channels, *hw)).shape[1]
        self.fc = layer_init(nn.Linear(n_flat, out_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.fc(self.net(x)))


class Bottleneck(nn.Module):
    """ResNet-50's 1x1 -> 3x3 (stride) -> 1x1 (x4 channels) block, GroupNorm as in DD-PPO."""

    def __init__(self, cin: int, planes: int, stride: int, groups: int):
        super().__init__()
        cout = 4 * planes
        self.branch = nn.Sequential(
            nn.Conv2d(cin, planes, 1, bias=False), nn.GroupNorm(groups, planes), nn.ReLU(),
            nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False), nn.GroupNorm(groups, planes), nn.ReLU(),
            nn.Conv2d(planes, cout, 1, bias=False), nn.GroupNorm(groups, cout),
        )
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.GroupNorm(groups, cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.branch(x) + (x if self.down is None else self.down(x)))


class ResNet50Encoder(nn.Module):
    """DD-PPO's visual encoder (habitat-lab rl/ddppo/policy/resnet_policy.py ResNetEncoder + resnet.py resnet50):
    2x2 average pool, 7x7/2 stem + 3x3/2 max pool, bottleneck stages [3, 4, 6, 3] from 32 base planes with
    GroupNorm(16), then a 3x3 compression conv to round(2048 / (h * w)) channels so the flattened map is ~2048
    wide at any resolution, then Linear -> ReLU. Total stride 64: 256x256 ends at 4x4, as in the paper."""

    def __init__(self, in_channels: int, hw: tuple[int, int], out_features: int, base: int = 32,
                 layers: tuple[int, ...] = (3, 4, 6, 3)):
        super().__init__()
        groups = base // 2
        mods: list[nn.Module] = [nn.AvgPool2d(2),
                                 nn.Conv2d(in_channels, base, 7, stride=2, padding=3, bias=False),
                                 nn.GroupNorm(groups, base), nn.ReLU(), nn.MaxPool2d(3, stride=2, padding=1)]
        cin = base
        for i, n in enumerate(layers):
            planes = base * 2 ** i
            for j in range(n):
                mods.append(Bottleneck(cin, planes, 2 if (i > 0 and j == 0) else 1, groups))
                cin = 4 * planes
        self.backbone = nn.Sequential(*mods)
        with torch.no_grad():
            fh, fw = self.backbone(torch.zeros(1, in_channels, *hw)).shape[2:]
        c = max(1, round(2048 / (fh * fw)))
        self.compression = nn.Sequential(nn.Conv2d(cin, c, 3, padding=1, bias=False), nn.GroupNorm(1, c), nn.ReLU(),
                                         nn.Flatten())
        self.fc = layer_init(nn.Linear(c * fh * fw, out_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.fc(self.compression(self.backbone(x))))


ENCODERS = {"cnn": SimpleCNN, "resnet": SmallResNet, "resnet50": ResNet50Encoder}


class Policy(nn.Module):
    def __init__(self, cfg: PolicyConfig | None = None):
        super().__init__()
        cfg = (cfg or PolicyConfig()).check()
        self.cfg = cfg
        in_ch = 1 + (3 if cfg.rgb else 0)
        if cfg.encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {cfg.encoder!r} (expected one of {', '.join(ENCODERS)})")
        self.encoder = ENCODERS[cfg.encoder](in_ch, tuple(cfg.depth), cfg.visual_features)
        self.goal_fc = nn.Linear(3, cfg.goal_features)  # DD-PPO: a plain linear, no activation
        self.prev_action_embed = nn.Embedding(cfg.num_actions + 1, cfg.action_features)  # index 0 = start

        rnn_in = cfg.visual_features + cfg.goal_features + cfg.action_features
        if cfg.rnn == "gru":
            self.rnn = nn.GRU(rnn_in, cfg.hidden, num_layers=cfg.rnn_layers)
        elif cfg.rnn == "lstm":
            self.rnn = nn.LSTM(rnn_in, cfg.hidden, num_layers=cfg.rnn_layers)
        else:
            raise ValueError(f"unknown rnn {cfg.rnn!r} (expected 'gru' or 'lstm')")
        for name, p in self.rnn.named_parameters():  # habitat's RNN init
            if "weight" in name:
                nn.init.orthogonal_(p)
            else:
                nn.init.constant_(p, 0.0)

        self.actor = layer_init(nn.Linear(cfg.hidden, cfg.num_actions), gain=0.01)  # near-uniform at start
        # Registered last and only for PPO, so a BC state dict is exactly the PPO one minus "critic.*".
        self.critic = layer_init(nn.Linear(cfg.hidden, 1), gain=1.0) if cfg.critic else None
        self.fast = True

    def set_fast(self, on: bool = True) -> "Policy":
        """The optimised forward/backward (masked GRU that does not cut the sequence, the last conv as a Linear
        where it covers its input) or the reference one; same function, float32 rounding apart. Weights unchanged."""
        self.fast = bool(on)
        for m in self.modules():
            if isinstance(m, SimpleCNN):
                m.fast = self.fast
        return self

    # ---- recurrent state -------------------------------------------------------------------------------------
    @property
    def num_recurrent_layers(self) -> int:
        """First dim of the packed hidden state: layers for GRU, 2 * layers (h then c) for LSTM."""
        return self.cfg.rnn_layers * (2 if self.cfg.rnn == "lstm" else 1)

    def initial_hidden(self, n: int, device: torch.device | str | None = None) -> torch.Tensor:
        if device is None:
            device = self.actor.weight.device
        return torch.zeros(self.num_recurrent_layers, n, self.cfg.hidden, device=device)

    def _run_rnn(self, x: torch.Tensor, hidden: torch.Tensor, masks: torch.Tensor):
        """x [T,N,D], hidden [L,N,H], masks [T,N] -> (out [T,N,H], hidden [L,N,H]).

        Semantics are those of a per-step loop `h = rnn_cell(x[t], h * masks[t])`. For speed we use habitat's
        trick: split time at every step where ANY env has mask 0, and run the fused RNN over each segment,
        zeroing the state of the resetting envs at the segment start. Inside a segment no mask is 0, so this is
        exactly the per-step loop. The fast path (GRU) runs that loop itself, without segments (fast_rnn.py).
        """
        if self.fast and self.cfg.rnn == "gru":
            return masked_gru(self.rnn, x, hidden, masks)
        T = x.shape[0]
        # Steps t >= 1 where some env starts a new episode; t = 0 is always a segment start.
        starts = ((masks[1:] == 0).any(dim=1).nonzero().squeeze(-1) + 1).tolist()
        bounds = [0] + starts + [T]
        outs = []
        for s, e in zip(bounds[:-1], bounds[1:]):
            hidden = hidden * masks[s].view(1, -1, 1)
            out, hidden = self._rnn_segment(x[s:e], hidden)
            outs.append(out)
        return torch.cat(outs, dim=0), hidden

    def _rnn_segment(self, x: torch.Tensor, hidden: torch.Tensor):
        if self.cfg.rnn == "lstm":
            L = self.cfg.rnn_layers
            out, (h, c) = self.rnn(x, (hidden[:L].contiguous(), hidden[L:].contiguous()))
            return out, torch.cat([h, c], dim=0)
        return self.rnn(x, hidden.contiguous())

    # ---- the one code path ---------------------------------------------------------------------------------
    def forward(self, obs: dict[str, torch.Tensor], prev_actions: torch.Tensor, masks: torch.Tensor,
                hidden: torch.Tensor):
        """obs["depth"] [T,N,H,W,1] in [0,1], float or already in cfg.depth_dtype (see depth_codec); obs["rgb"] uint8 [T,N,H,W,3] if cfg.rgb;
        obs["pointgoal"] (or habitat's "pointgoal_with_gps_compass") float [T,N,2] = [rho, -phi]; prev_actions int64 [T,N] (the raw previous action;
        its value at a mask-0 step is ignored); masks float [T,N] (0 = first step of an episode);
        hidden [L,N,H] = state BEFORE step 0.
        Returns logits [T,N,A], value [T,N] (None without critic), hidden after step T-1 [L,N,H]."""
        depth = obs["depth"]
        T, N = depth.shape[:2]
        masks = masks.to(torch.float32)
        # Visual: fold time into batch, channels first.
        img = depth_codec.to_float(depth.reshape(T * N, *depth.shape[2:]), self.cfg.depth_dtype)
        if self.cfg.rgb:
            rgb = obs["rgb"].reshape(T * N, *obs["rgb"].shape[2:]).to(torch.float32) / 255.0
            img = torch.cat([img, rgb], dim=-1)
        vis = self.encoder(img.permute(0, 3, 1, 2))
        # Goal: the angle goes through cos/sin so -pi and pi look the same to the net.
        pg = obs["pointgoal"] if "pointgoal" in obs else obs["pointgoal_with_gps_compass"]  # habitat's key
        pg = pg.reshape(T * N, 2).to(torch.float32)
        goal = self.goal_fc(torch.stack([pg[:, 0], torch.cos(pg[:, 1]), torch.sin(pg[:, 1])], dim=-1))
        # Previous action: embedded at a + 1; the mask sends episode starts to index 0 (habitat's formula).
        idx = ((prev_actions.reshape(T * N).long() + 1) * masks.reshape(T * N).long()).clamp_(min=0)
        act = self.prev_action_embed(idx)

        x = torch.cat([vis, goal, act], dim=-1).view(T, N, -1)
        out, hidden = self._run_rnn(x, hidden, masks)
        logits = self.actor(out)
        value = self.critic(out).squeeze(-1) if self.critic is not None else None
        return logits, value, hidden

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], prev_actions: torch.Tensor, masks: torch.Tensor,
            hidden: torch.Tensor, deterministic: bool = False, generator: torch.Generator | None = None):
        """One step for N envs: obs values [N,...], prev_actions [N], masks [N], hidden [L,N,H].
        Returns actions int64 [N], log_probs [N], values [N] (None without critic), hidden [L,N,H].
        Sampling uses torch.multinomial so a seeded `generator` makes rollouts reproducible."""
        obs1 = {k: v.unsqueeze(0) for k, v in obs.items()}
        logits, value, hidden = self.forward(obs1, prev_actions.unsqueeze(0), masks.unsqueeze(0), hidden)
        logp_all = torch.log_softmax(logits[0], dim=-1)
        if deterministic:
            actions = logp_all.argmax(dim=-1)
        else:
            probs = logp_all.exp()
            if generator is not None and generator.device != probs.device:  # a CPU generator drives a GPU policy
                probs = probs.cpu()
            actions = torch.multinomial(probs, 1, generator=generator).squeeze(-1).to(logp_all.device)
        log_probs = logp_all.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        return actions, log_probs, (value[0] if value is not None else None), hidden


# ---- weights as plain arrays (wire + checkpoints) ----------------------------------------------------------------
def export_weights(model: nn.Module) -> dict[str, np.ndarray]:
    """{state-dict name: float array} copies on the CPU, safe to send while the model keeps training."""
    return {k: v.detach().cpu().numpy().copy() for k, v in model.state_dict().items()}


def import_weights(model: nn.Module, weights: dict[str, np.ndarray]) -> None:
    """Load arrays into `model` in place. Names and shapes must match exactly; the first mismatch raises a
    ValueError naming the key (a BC net loading PPO weights fails on 'critic.*', by design)."""
    state = model.state_dict()
    missing = sorted(set(state) - set(weights))
    unexpected = sorted(set(weights) - set(state))
    if missing:
        raise ValueError(f"import_weights: missing key {missing[0]!r} ({len(missing)} missing in all)")
    if unexpected:
        raise ValueError(f"import_weights: unexpected key {unexpected[0]!r} ({len(unexpected)} unexpected in all)")
    for k, t in state.items():
        arr = np.asarray(weights[k])
        if tuple(arr.shape) != tuple(t.shape):
            raise ValueError(f"import_weights: shape mismatch for key {k!r}: got {tuple(arr.shape)}, "
                             f"model has {tuple(t.shape)}")
    with torch.no_grad():
        for k, t in state.items():
            # np.array copies, so read-only zero-copy views from the wire decoder are fine; copy_ casts dtype
            # and moves to the model's device.
            t.copy_(torch.from_numpy(np.array(weights[k])))
