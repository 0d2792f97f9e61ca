"""Checkpoints: one torch file per learner update, written atomically and checksummed, read without pickle.

    save_checkpoint(path, policy_state=policy.state_dict(), policy_config=to_dict(policy.cfg),
                    env_config=to_dict(env_cfg), algo="ppo", update=k, env_steps=n,
                    extra={"optimizer": opt.state_dict(), "rng": ..., "config": to_dict(train_cfg)})
    ckpt = load_checkpoint(path)                       # CheckpointError (one line) if missing/corrupt/truncated
    policy = policy_from_checkpoint(ckpt, camera=env_cfg.camera)   # CheckpointError on another arch/camera

File layout: `{run}/checkpoints/ckpt-{update:06d}.pt` (checkpoint_path / list_checkpoints). The file is a plain
`torch.save` of {"format", "sha256", "payload"}; the payload holds only tensors, str/int/float/bool/None, lists
and dicts, so `torch.load(weights_only=True)` reads it (no pickle of arbitrary objects). `sha256` is a digest of
the payload's canonical form (keys sorted, each tensor's dtype, shape and bytes), so a flipped or cut-off file
is detected even where torch's own zip reader would accept it.

Writing: temp file in the same folder -> fsync -> os.replace -> fsync of the folder. A reader (the evaluator
watching the folder) therefore sees either no file or the whole file under the final name; temp files start
with "." and never match the checkpoint pattern.
"""
from __future__ import annotations

import hashlib
import io
import os
import re
import struct
from dataclasses import dataclass, field, asdict
from pathlib import Path

import torch

from nav_common.errors import CheckpointError
from nav_common.files import atomic_write
from nav_common.agent.policy import Policy, PolicyConfig
from nav_common.config import from_dict, to_dict
from nav_common.sim.settings import EnvConfig

FORMAT = "navfleet-checkpoint-v1"
_NAME = re.compile(r"^ckpt-(\d{6,})\.pt$")


@dataclass
class Checkpoint:
    path: Path
    algo: str  # "ppo" | "bc"
    update: int  # learner update (PPO) or epoch (BC) that produced these weights; names the file
    env_steps: int  # environment steps consumed by training so far
    policy_config: dict  # to_dict(PolicyConfig)
    env_config: dict  # to_dict(EnvConfig): the camera the policy was trained for, the episode caps
    policy_state: dict[str, torch.Tensor]  # Policy.state_dict()
    extra: dict = field(default_factory=dict)  # optimizer state, rng states, counters, the full run config


# ---- names ---------------------------------------------------------------------------------------------------------
def checkpoint_path(run_dir: str | Path, update: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"ckpt-{int(update):06d}.pt"


def checkpoint_step(path: str | Path) -> int | None:
    """The update number in a checkpoint file name, None for any other name (temp files included)."""
    m = _NAME.match(Path(path).name)
    return int(m.group(1)) if m else None


def list_checkpoints(folder: str | Path) -> list[tuple[int, Path]]:
    """(update, path) of every checkpoint file in `folder`, in step order ([] if the folder does not exist)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(checkpoint_step(p), p) for p in folder.iterdir()]
    return sorted((s, p) for s, p in found if s is not None)


# ---- checksum ------------------------------------------------------------------------------------------------------
def _digest(h, x) -> None:
    """Feed a canonical, type-tagged encoding of x into hash h (dict keys sorted: insertion order is not data)."""
    if isinstance(x, torch.Tensor):
        t = x.detach().cpu().contiguous()
        h.update(b"T" + str(t.dtype).encode() + struct.pack(f"<{t.dim() + 1}q", t.dim(), *t.shape))
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    elif isinstance(x, dict):
        h.update(b"D" + struct.pack("<q", len(x)))
        for k in sorted(x, key=lambda k: (type(k).__name__, str(k))):
            _digest(h, k)
            _digest(h, x[k])
    elif isinstance(x, (list, tuple)):
        h.update((b"L" if isinstance(x, list) else b"U") + struct.pack("<q", len(x)))
        for v in x:
            _digest(h, v)
    elif x is None or isinstance(x, (bool, int, float, str)):
        h.update(type(x).__name__.encode() + b":" + repr(x).encode() + b";")
    else:
        raise CheckpointError(f"checkpoint payload holds a {type(x).__name__}: only tensors, numbers, strings, "
                              "lists and dicts can be saved (torch.load(weights_only=True) reads nothing else)")


def payload_sha256(payload: dict) -> str:
    h = hashlib.sha256()
    _digest(h, payload)
    return h.hexdigest()


# ---- save / load ---------------------------------------------------------------------------------------------------
def _remove_orphan_temps(folder: Path) -> None:
    """Temp files of writers that died mid-write (kill -9): their pid is gone, so nobody will finish them."""
    for f in folder.glob(".ckpt-*.tmp"):
        try:
            pid = int(f.name.rsplit(".", 2)[-2])
            os.kill(pid, 0)  # raises if no such process
        except ProcessLookupError:
            f.unlink(missing_ok=True)
        except (ValueError, PermissionError, OSError):
            pass  # not our naming, or another user's live process: leave it


def save_checkpoint(path: str | Path, *, policy_state: dict, policy_config: dict, env_config: dict, algo: str,
                    update: int, env_steps: int, extra: dict | None = None) -> Path:
    """Write one checkpoint atomically (see the module docstring); returns the path."""
    path = Path(path)
    payload = {"algo": str(algo), "update": int(update), "env_steps": int(env_steps),
               "policy_config": dict(policy_config), "env_config": dict(env_config),
               "policy_state": {k: v.detach().cpu() for k, v in policy_state.items()}, "extra": dict(extra or {})}
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "sha256": payload_sha256(payload), "payload": payload}, buf)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphan_temps(path.parent)
    try:
        atomic_write(path, buf.getbuffer())
    except OSError as e:  # disk full, quota, read-only: the temp file goes, the previous checkpoint stays whole
        raise CheckpointError(f"checkpoint {path}: cannot write ({e.strerror or type(e).__name__}); the previous "
                              f"checkpoint is intact: free space in {path.parent} and resume") from None
    return path


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read and verify a checkpoint; a missing, truncated, corrupt or foreign file raises a one-line
    CheckpointError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a cut-off zip or a non-torch file
        first = (str(e).splitlines() or [type(e).__name__])[0][:120]
        raise CheckpointError(f"checkpoint {path}: unreadable (truncated or not a checkpoint: {first})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("payload"), dict):
        raise CheckpointError(f"checkpoint {path}: not a {FORMAT} file")
    p = data["payload"]
    if payload_sha256(p) != data.get("sha256"):
        raise CheckpointError(f"checkpoint {path}: checksum mismatch (the file is corrupt)")
    try:
        return Checkpoint(path, p["algo"], int(p["update"]), int(p["env_steps"]), dict(p["policy_config"]),
                          dict(p["env_config"]), dict(p["policy_state"]), dict(p.get("extra", {})))
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: missing or bad field ({type(e).__name__}: {e})") from None


# ---- policy --------------------------------------------------------------------------------------------------------
_ARCH_KEYS = ("encoder", "depth", "rgb", "hidden", "rnn", "rnn_layers", "num_actions", "visual_features",
              "goal_features", "action_features")  # `critic` is not architecture: BC and PPO nets act the same


def _same(a, b) -> bool:
    norm = lambda v: list(v) if isinstance(v, (list, tuple)) else v  # noqa: E731 - tuples come back as lists
    return norm(a) == norm(b)


def policy_from_checkpoint(ckpt: Checkpoint, camera=None, policy=None):
    """The checkpoint's Policy (eval mode). `camera` (a CameraSpec) and `policy` (a PolicyConfig or a dict of
    PolicyConfig fields) are what the caller expects; any difference raises a one-line CheckpointError naming
    the first mismatching setting."""

    where = f"checkpoint {ckpt.path}"
    try:
        cfg = from_dict(PolicyConfig, ckpt.policy_config)
        env = from_dict(EnvConfig, ckpt.env_config)
    except ValueError as e:
        raise CheckpointError(f"{where}: bad stored config: {e}") from None
    if policy is not None:
        want = to_dict(policy) if not isinstance(policy, dict) else policy
        for k in (k for k in _ARCH_KEYS if k in want):
            if not _same(getattr(cfg, k), want[k]):
                raise CheckpointError(f"{where}: another architecture: policy.{k} is {to_dict(getattr(cfg, k))!r}, "
                                      f"expected {to_dict(want[k])!r}")
    if camera is not None:
        have, want = asdict(env.camera), asdict(camera)
        for k in have:
            if not _same(have[k], want[k]):
                raise CheckpointError(f"{where}: another camera: env.camera.{k} is {have[k]!r}, expected {want[k]!r}")
    if tuple(cfg.depth) != (env.camera.height, env.camera.width) or cfg.rgb != env.camera.rgb:
        raise CheckpointError(f"{where}: the policy's input {tuple(cfg.depth)} rgb={cfg.rgb} does not match its "
                              f"camera {env.camera.height}x{env.camera.width} rgb={env.camera.rgb}")
    net = Policy(cfg)
    state = net.state_dict()
    missing, unexpected = sorted(set(state) - set(ckpt.policy_state)), sorted(set(ckpt.policy_state) - set(state))
    if missing or unexpected:
        k = (missing or unexpected)[0]
        raise CheckpointError(f"{where}: weights do not fit its policy config ({'missing' if missing else 'unexpected'} "
                              f"{k!r})")
    for k, t in state.items():
        if tuple(ckpt.policy_state[k].shape) != tuple(t.shape):
            raise CheckpointError(f"{where}: weights do not fit its policy config ({k!r} has shape "
                                  f"{tuple(ckpt.policy_state[k].shape)}, the net {tuple(t.shape)})")
    net.load_state_dict(ckpt.policy_state, strict=True)
    return net.eval()
