"""The learner keeps freed memory in its heap (nav_common/heap.py, TrainConfig.retain_heap): a big buffer freed
and allocated again is served from the heap, not mapped and faulted in afresh. Counted in minor page faults (a
counter the kernel keeps, not a clock), in a child process each, so this test process's allocator is untouched."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from nav_common.heap import _libc

CHILD = r"""
import json, resource, sys
import torch
from nav_learner.policy_init import process_settings
from nav_learner.train_config import TrainConfig
process_settings(TrainConfig(retain_heap=sys.argv[1] == "on"))
faults = []
for _ in range(8):  # 64 MiB: above glibc's largest dynamic mmap threshold (32 MiB), so mmapped by default
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    x = torch.ones(16 << 20)  # touches every page
    del x
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
print(json.dumps(faults))
"""


def faults(mode: str) -> list[int]:
    out = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(_libc() is None, reason="glibc only: another allocator has no such setting")
def test_retained_heap_reuses_freed_buffers():
    pages = (64 << 20) // 4096
    default, kept = faults("off"), faults("on")
    # glibc's default maps every 64 MiB buffer afresh: each one faults in (nearly) all of its pages
    assert min(default[1:]) > 0.9 * pages, default
    # retained: the first buffers grow the heap (measured: one or two of the first three, as small allocations in
    # between take a piece of a freed block), the later ones reuse it
    assert sum(f > 0.5 * pages for f in kept) <= 3 and max(kept[-4:]) < 0.01 * pages, kept
