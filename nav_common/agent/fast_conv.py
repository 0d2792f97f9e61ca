"""SimpleCNN's fast path: channels-last convolutions, and the last conv as a Linear where its kernel covers
the whole map (3x3 on 3x3 at 32x32 depth); the same sums as nn.Conv2d, float32 rounding apart, same weights.
When acting (no gradient, a CPU batch of at most GEMM_MAX_BATCH frames) every conv is one patch GEMM instead
(`conv_nhwc`): at batch 8 mkldnn's per-call cost dominates (the three convs 560-640 us against 340-370 us as GEMMs
on one thread; 580 vs 400 us at 16; at 64 mkldnn wins, 1.8 vs 2.0 ms).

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
    return tuple(conv.kernel_size) == tuple(hw) and gemm_ok([conv])


def as_linear(x: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """conv(x) for a conv that `covers` x [B, C, H, W] (any memory format) -> [B, Cout, 1, 1]."""
    return F.linear(x.flatten(1), conv.weight.flatten(1), conv.bias)[:, :, None, None]


GEMM_MAX_BATCH = 32  # frames; measured crossover between 16 (GEMMs faster) and 64 (mkldnn faster)


def gemm_ok(convs: list[nn.Conv2d]) -> bool:
    """Every conv plain (no padding, dilation or groups): `conv_nhwc` computes it."""
    return all(not isinstance(c.padding, str) and tuple(c.padding) == (0, 0) and tuple(c.dilation) == (1, 1)
               and c.groups == 1 for c in convs)


def conv_nhwc(x: torch.Tensor, conv: nn.Conv2d) -> torch.Tensor:
    """conv(x) for x [B, H, W, C] (channels last) -> [B, OH, OW, Cout]: every kernel-sized patch as a row (one
    strided view, one copy) times the weight as [Cout, KH*KW*C]. No-grad use: a gradient through the patch view
    would be a slow scatter."""
    x = x.contiguous()
    B, H, W, C = x.shape
    (kh, kw), (sh, sw) = conv.kernel_size, conv.stride
    oh, ow = (H - kh) // sh + 1, (W - kw) // sw + 1
    s = x.stride()
    rows = x.as_strided((B, oh, ow, kh, kw, C), (s[0], sh * s[1], sw * s[2], s[1], s[2], s[3]))
    w = conv.weight.permute(0, 2, 3, 1).reshape(conv.out_channels, kh * kw * C)
    return F.linear(rows.reshape(B * oh * ow, kh * kw * C), w, conv.bias).view(B, oh, ow, conv.out_channels)
