"""`--device auto|cpu|cuda|cuda:N`: where a process keeps its policy and tensors. Every tensor path takes the
device from the policy's parameters (no hidden .cuda()); this only turns the flag into a torch.device, with a
one-line error for what cannot work here. torch is imported where a device is made, not here: TrainConfig.check
and the command lines import this module, and their --help must not load torch."""
from __future__ import annotations

import re
from typing import TYPE_CHECKING
import os

if TYPE_CHECKING:
    import torch

CHOICES = "auto, cpu, cuda or cuda:N"


def check_spelling(name: str, flag: str = "--device") -> None:
    if not (name in ("auto", "cpu", "cuda") or re.fullmatch(r"cuda:\d+", str(name))):
        raise ValueError(f"{flag} {name!r}: expected {CHOICES}")


def resolve(name: str = "auto", flag: str = "--device") -> torch.device:
    """auto -> cuda (device 0) when torch sees a GPU, else cpu. cuda / cuda:N where none is visible, or N out of
    range, is a ValueError naming the flag and the way out."""
    import torch  # lazy: the CLIs' parsers import this module (check_spelling); --help loads no torch

    check_spelling(name, flag)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        build = "a CPU-only torch build" if torch.version.cuda is None else "no GPU visible (CUDA_VISIBLE_DEVICES?)"
        raise ValueError(f"{flag} {name}: torch sees no CUDA device here ({build}); use {flag} cpu or auto")
    dev = torch.device(name)
    if dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ValueError(f"{flag} {name}: only {torch.cuda.device_count()} CUDA device(s) here (cuda:0 .. "
                         f"cuda:{torch.cuda.device_count() - 1})")
    return dev


def of(module: torch.nn.Module) -> torch.device:
    """The device a module's parameters live on (cpu for a module without any)."""
    import torch

    p = next(module.parameters(), None)
    return p.device if p is not None else torch.device("cpu")


def for_rank(name: str, rank: int) -> torch.device:
    """A learner rank's device: `cuda` means one GPU per rank (LOCAL_RANK under torchrun, else the rank, modulo
    the GPUs of this host); cuda:N and cpu are taken as given."""

    import torch

    dev = resolve(name)
    if dev.type == "cuda" and (name in ("auto", "cuda")):
        local = int(os.environ.get("LOCAL_RANK", rank))
        return torch.device("cuda", local % torch.cuda.device_count())
    return dev


def prepare(policy: torch.nn.Module, name: str = "auto", compile: bool = False) -> torch.nn.Module:
    """The policy on its device and, with `compile`, its visual encoder under torch.compile (the same module
    object and parameter names, so export_weights / checkpoints are unchanged)."""
    policy = policy.to(resolve(name))
    if compile and hasattr(policy, "encoder"):
        policy.encoder.compile()  # in place: the state-dict names stay; the encoder is a static graph, the RNN not
    return policy
