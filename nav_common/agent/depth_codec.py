"""Depth on the wire: float32 (as rendered), float16 or uint8, quantised ONCE, the same way everywhere.

The policy sees the quantised depth wherever it runs: the actor quantises each observation before acting on it
(rollout.py), the chunk carries those bytes, the learner's Policy.forward decodes them with the same function,
and a Policy given float depth (evaluation, BC rendering, the local trainer) quantises it itself first. So the
log-probs the learner re-computes are the actor's own (PPO's first ratio stays 1 to float rounding) and the
evaluator sees what training saw. Depth is normalised to [0, 1] by the env (0 = min_depth, 1 = max_depth):
uint8 keeps steps of 1/255 of the range (3.9 cm at 10 m), float16 a relative 2^-11 (<= 0.5 mm at 1 m).
Bytes per 32x32 step: 4096 (float32), 2048 (float16), 1024 (uint8).
"""
from __future__ import annotations

import numpy as np
import torch

from nav_common.agent.policy_config import DEPTH_DTYPES, check_depth_dtype as check  # noqa: F401  (torch-free)

WIRE_DTYPE = {"float32": "<f4", "float16": "<f2", "uint8": "|u1"}  # wire.py's dtype strings
_TORCH = {"float32": torch.float32, "float16": torch.float16, "uint8": torch.uint8}


def quantize(depth: torch.Tensor, name: str) -> torch.Tensor:
    """Float depth in [0, 1] -> the wire dtype `name` (uint8: round(255 d), half to even; float16: IEEE rounding).
    Already-quantised input passes through unchanged."""
    if depth.dtype == _TORCH[name]:
        return depth
    d = depth.to(torch.float32)
    if name == "uint8":
        return torch.round(d.clamp(0.0, 1.0) * 255.0).to(torch.uint8)
    return d.to(_TORCH[name])


def to_float(depth: torch.Tensor, name: str) -> torch.Tensor:
    """What the network sees: float32 depth as quantised under `name` (decoded, or quantised then decoded)."""
    q = quantize(depth, name)
    if q.dtype == torch.uint8:
        return q.to(torch.float32) / 255.0
    return q.to(torch.float32)


def quantize_obs(obs: dict[str, np.ndarray], name: str) -> dict[str, np.ndarray]:
    """An env observation (numpy, [N, ...]) with its depth in the wire dtype; others untouched. No copy for
    float32."""
    if name == "float32" or "depth" not in obs:
        return obs
    return {**obs, "depth": quantize(torch.from_numpy(np.ascontiguousarray(obs["depth"])), name).numpy()}
