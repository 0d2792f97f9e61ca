"""The navfleet message kinds on top of wire.py: what each carries and the Expect a receiver checks it with.

chunk (actor -> learner, PPO), policy version k, T' <= T steps of B envs (T' < T after preemption):
    obs/<key> [T',B,...] (depth <f4, <f2 or |u1 [T',B,H,W,1] (PolicyConfig.depth_dtype), pointgoal_with_gps_compass <f4 [T',B,2], rgb |u1 ...),
    the per-step fields prev_actions ... truncation_values [T',B] (names, dtypes, bounds and order:
    nav_common.agent.step_schema.STEP_FIELDS), hidden <f4 [L,B,H] (RNN state before step 0), bootstrap_value <f4 [B];
    meta {"steps": T', "episodes": [ended-episode metrics], "returns": [their returns], "collect_s": s}
trajectory (actor -> learner, BC): one whole expert episode as what determines it (the learner renders its
    observations on demand, nav_common.data.demos): actions <i8 [L], positions <f8 [P,3] and yaws <f8 [P], the
    env's pose before each action and after the last (P = L + 1, checked by the learner);
    meta {"episode_id": id, "metrics": {...}}
weights (learner -> actors): "w/<state-dict name>" arrays of the policy, version = k
spec (learner queryable): no arrays; meta {"spec": RunSpec as a dict, "episodes": [habitat episode dicts]}
control (learner -> actors): no arrays; meta {"cmd": "preempt", "min_steps": m} (stop version `version`'s
    rollout once >= m steps are done), {"cmd": "stop"} (exit), {"cmd": "assign", "worker": id,
    "episodes": [ids]} (BC: replay these), {"cmd": "recollect", "workers": [ids]} (the learner never got their
    chunk of `version`: collect it again)
checkpoint (learner -> evaluator): meta {"path": str, "update": k, "env_steps": n}
metrics: meta {name: number}
"""
from __future__ import annotations

import numpy as np

import math

from nav_common.agent.depth_codec import WIRE_DTYPE
from nav_common.agent.step_schema import BIG as _BIG, STEP_DIMS, STEP_FIELDS
from nav_common.transport.wire import ArraySpec, Expect, Message, WireError


def obs_spec_of(depth_hw: tuple[int, int], rgb: bool, depth_dtype: str = "float32"
                ) -> dict[str, tuple[tuple[int, ...], str]]:
    """Per-env observation shapes and wire dtypes of the env/policy config (depth_dtype: PolicyConfig's,
    nav_common.agent.depth_codec: float32 <f4, float16 <f2, uint8 |u1)."""
    h, w = depth_hw
    out = {"depth": ((h, w, 1), WIRE_DTYPE[depth_dtype]),
           "pointgoal_with_gps_compass": ((2,), "<f4")}  # habitat's key, as the env
    if rgb:
        out["rgb"] = ((h, w, 3), "|u1")
    return out


EPISODE_KEYS = ("success", "spl", "soft_spl", "distance_to_goal", "path_length", "collisions", "steps")


def _num(v, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi):
        raise WireError("meta", f"{what} = {str(v)[:40]} is not a number in [{lo:g}, {hi:g}]")
    return v


def _numbers(v, what: str, most: int) -> list:
    if not isinstance(v, list) or len(v) > most:
        raise WireError("meta", f"{what} is not a list of <= {most} items")
    return v


def check_chunk_meta(msg: Message) -> None:
    """What the learner reads from a chunk's meta: steps = T' (the arrays' first dim) if given, ended-episode metrics
    (summarize's keys, numbers), their returns, and the timing floats."""
    T, B = msg.arrays["actions"].shape
    m = msg.meta
    if "steps" in m and (m["steps"] != T or isinstance(m["steps"], bool)):
        raise WireError("meta", f"chunk meta steps {str(m.get('steps'))[:20]} != the arrays' {T} steps")
    eps = _numbers(m.get("episodes", []), "chunk meta episodes", T * B)
    for e in eps:
        if not isinstance(e, dict):
            raise WireError("meta", "chunk meta episodes holds a non-map")
        for k in EPISODE_KEYS:
            _num(e.get(k), f"episode {k}", -_BIG, _BIG)
    rets = _numbers(m.get("returns", []), "chunk meta returns", T * B)
    if len(rets) != len(eps):
        raise WireError("meta", f"{len(rets)} returns for {len(eps)} episodes")
    for r in rets:
        _num(r, "episode return", -_BIG, _BIG)
    for k in ("collect_s", "sent_at"):
        if k in m:
            _num(m[k], f"chunk meta {k}", 0.0, 1e12)


def check_trajectory_meta(msg: Message) -> None:
    if not isinstance(msg.meta.get("episode_id"), str):
        raise WireError("meta", "trajectory meta episode_id missing or not a string")


def check_control_meta(msg: Message) -> None:
    m, cmd = msg.meta, msg.meta.get("cmd")
    if cmd == "preempt":
        _num(m.get("min_steps"), "preempt min_steps", 1, 1 << 31)
        if not isinstance(m["min_steps"], int):
            raise WireError("meta", "preempt min_steps is not an int")
    elif cmd == "assign":
        if not isinstance(m.get("worker"), str) or not all(isinstance(e, str) for e in _numbers(
                m.get("episodes"), "assign episodes", 1 << 20)):
            raise WireError("meta", "assign needs worker (str) and episodes (list of str)")
    elif cmd == "recollect":
        if not all(isinstance(w, str) for w in _numbers(m.get("workers"), "recollect workers", 1 << 16)):
            raise WireError("meta", "recollect needs workers (list of str)")
    elif cmd != "stop":
        raise WireError("meta", f"unknown control cmd {str(cmd)[:30]}")


def check_checkpoint_meta(msg: Message) -> None:
    """An announcement names its update (= the message version) and a checkpoint file of that name."""
    m = msg.meta
    if not isinstance(m.get("update"), int) or isinstance(m["update"], bool) or not 0 <= m["update"] < 10 ** 9 \
            or m["update"] != msg.version:
        raise WireError("meta", "checkpoint meta update missing, out of range or != the message version")
    if not isinstance(m.get("path"), str) or not m["path"].endswith(f"ckpt-{m['update']:06d}.pt"):
        raise WireError("meta", "checkpoint meta path does not name ckpt-<update>.pt")


def chunk_specs(obs: dict, hidden_shape: tuple[int, int], num_actions: int) -> dict[str, ArraySpec]:
    # Plausible float ranges (step_schema.BIG: finite but absurd values would overflow the PPO ratio or the value
    # loss); float16 depth (PolicyConfig.depth_dtype) is checked against a bound float16 can hold (1e6 overflows it)
    fbound = {"<f2": (-6.5e4, 6.5e4), "<f4": (-_BIG, _BIG), "<f8": (-_BIG, _BIG)}
    specs = {f"obs/{k}": ArraySpec(dt, ("T", "B", *shape), bound=fbound.get(dt)) for k, (shape, dt) in obs.items()}
    for f in STEP_FIELDS:
        specs[f.name] = ArraySpec(f.dtype, STEP_DIMS, range=(0, num_actions) if f.action else None, bound=f.bound)
    specs["hidden"] = ArraySpec("<f4", (hidden_shape[0], "B", hidden_shape[1]), bound=(-_BIG, _BIG))
    specs["bootstrap_value"] = ArraySpec("<f4", ("B",), bound=(-_BIG, _BIG))
    return specs


def trajectory_specs(num_actions: int) -> dict[str, ArraySpec]:
    # BC streams what an expert trajectory is (actions, poses); the learner renders observations on demand.
    return {"actions": ArraySpec("<i8", ("L",), range=(0, num_actions)),
            "positions": ArraySpec("<f8", ("P", 3), bound=(-_BIG, _BIG)),
            "yaws": ArraySpec("<f8", ("P",), bound=(-_BIG, _BIG))}


def weights_specs(state: dict) -> dict[str, ArraySpec]:
    """From a state dict (torch tensors or arrays) of the receiver's own model: names, dtypes, shapes exact."""
    out = {}
    for k, v in state.items():
        a = v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)
        out[f"w/{k}"] = ArraySpec(a.dtype.str, tuple(a.shape))
    return out


def learner_expect(run: str, obs: dict, hidden_shape, num_actions: int, max_steps: int, max_envs: int,
                   max_episode_len: int) -> Expect:
    return Expect(run, {"chunk": chunk_specs(obs, hidden_shape, num_actions),
                        "trajectory": trajectory_specs(num_actions), "metrics": None},
                  bounds={"T": (1, max_steps), "B": (1, max_envs), "L": (1, max_episode_len),
                          "P": (2, max_episode_len + 1)},
                  meta={"chunk": check_chunk_meta, "trajectory": check_trajectory_meta})


def actor_expect(run: str, state: dict | None = None) -> Expect:
    kinds: dict = {"control": None, "spec": None}
    if state is not None:
        kinds["weights"] = weights_specs(state)
    return Expect(run, kinds, meta={"control": check_control_meta})


def eval_expect(run: str) -> Expect:
    """What nav-eval accepts on nav/<run>/checkpoint."""
    return Expect(run, {"checkpoint": None}, meta={"checkpoint": check_checkpoint_meta})


def storage_arrays(storage, bootstrap_value) -> dict[str, np.ndarray]:
    """The filled prefix of a nav_common.agent.rollout.RolloutStorage plus the bootstrap value [B] as chunk
    arrays (views of the storage: encode copies them once)."""
    n = storage.step
    arrays = {f"obs/{k}": v[:n] for k, v in storage.obs.items()}
    for f in STEP_FIELDS:
        arrays[f.name] = getattr(storage, f.name)[:n]
    arrays["hidden"] = storage.hidden
    bv = bootstrap_value.detach().cpu().numpy() if hasattr(bootstrap_value, "detach") else bootstrap_value
    arrays["bootstrap_value"] = np.asarray(bv, np.float32).reshape(storage.num_envs)
    return arrays


def weights_arrays(state: dict) -> dict[str, np.ndarray]:
    return {f"w/{k}": (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)) for k, v in state.items()}


def weights_from_arrays(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k[2:]: v for k, v in arrays.items() if k.startswith("w/")}
