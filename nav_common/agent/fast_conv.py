"""SimpleCNN's fast path: channels-last convolutions, and the last conv as a Linear where its kernel covers
the whole map (3x3 on 3x3 at 32x32 depth); the same sums as nn.Conv2d, float32 rounding apart, same weights.

Measured at the benchmark's sizes (32x32 depth, 512 frames a minibatch, one thread, thread CPU time, min of 10
interleaved runs, dense output gradient): forward + backward of the encoder 40.6 ms NCHW (11.4 + 29.2) vs 38.4 ms
channels-last + Linear (11.0 + 27.4). Also tried and dropped, each slower in the whole update on this box: conv1
as one im2col GEMM on a strided view (its reshape copy costs what mkldnn's 1-channel weight gradient saves),
conv2 as im2col GEMMs with a hand-written col2im (33.6 ms vs mkldnn's 25.8 ms for its forward + backward) and
via space-to-depth (28.9 ms). conv2's backward (mkldnn) is the encoder's floor here: ~60 % of it.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def covers(conv: nn.Conv2d, hw: tuple[int, int]) -> bool:
    """The conv's kernel spans its whole (unpadded) input: it is a Linear over the flattened map."""
    return (tuple(conv.kernel_size) == tuple(hw) and not isinstance(conv.padding, str)
            and tuple(conv.padding) == (0, 0) and conv.groups == 1)


def as_linear(x: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """conv(x) for a conv that `covers` x [B, C, H, W] (any memory format) -> [B, Cout, 1, 1]."""
    return F.linear(x.flatten(1), conv.weight.flatten(1), conv.bias)[:, :, None, None]
