"""The navfleet message kinds on top of wire.py: what each carries and the Expect a receiver checks it with.

chunk (actor -> learner, PPO), policy version k, T' <= T steps of B envs (T' < T after preemption):
    obs/<key> [T',B,...] (depth <f4 [T',B,H,W,1], pointgoal_with_gps_compass <f4 [T',B,2], rgb |u1 ...), prev_actions <i8,
    masks <f4, actions <i8, log_probs <f4, values <f4, rewards <f4, dones |b1, truncated |b1,
    truncation_values <f4 (all [T',B]), hidden <f4 [L,B,H] (RNN state before step 0), bootstrap_value <f4 [B];
    meta {"steps": T', "episodes": [ended-episode metrics], "returns": [their returns], "collect_s": s}
trajectory (actor -> learner, BC): one whole expert episode as what determines it (the learner renders its
    observations on demand, nav_common.data.demos): actions <i8 [L], positions <f8 [P,3] and yaws <f8 [P], the
    env's pose before each action and after the last (P = L + 1, checked by the learner);
    meta {"episode_id": id, "metrics": {...}}
weights (learner -> actors): "w/<state-dict name>" arrays of the policy, version = k
spec (learner queryable): no arrays; meta {"spec": RunSpec as a dict, "episodes": [habitat episode dicts]}
control (learner -> actors): no arrays; meta {"cmd": "preempt", "min_steps": m} (stop version `version`'s
    rollout once >= m steps are done), {"cmd": "stop"} (exit), {"cmd": "assign", "worker": id,
    "episodes": [ids]} (BC: replay these)
checkpoint (learner -> evaluator): meta {"path": str, "update": k, "env_steps": n}
metrics: meta {name: number}
"""
from __future__ import annotations

import numpy as np

from nav_common.transport.wire import ArraySpec, Expect

STEP_FIELDS = ("prev_actions", "masks", "actions", "log_probs", "values", "rewards", "dones", "truncated",
               "truncation_values")
_STEP_DTYPES = {"prev_actions": "<i8", "masks": "<f4", "actions": "<i8", "log_probs": "<f4", "values": "<f4",
                "rewards": "<f4", "dones": "|b1", "truncated": "|b1", "truncation_values": "<f4"}


def obs_spec_of(depth_hw: tuple[int, int], rgb: bool) -> dict[str, tuple[tuple[int, ...], str]]:
    """Per-env observation shapes and wire dtypes of the env/policy config."""
    h, w = depth_hw
    out = {"depth": ((h, w, 1), "<f4"), "pointgoal_with_gps_compass": ((2,), "<f4")}  # habitat's key, as the env
    if rgb:
        out["rgb"] = ((h, w, 3), "|u1")
    return out


def chunk_specs(obs: dict, hidden_shape: tuple[int, int], num_actions: int) -> dict[str, ArraySpec]:
    specs = {f"obs/{k}": ArraySpec(dt, ("T", "B", *shape)) for k, (shape, dt) in obs.items()}
    for name in STEP_FIELDS:
        rng = (0, num_actions) if name in ("actions", "prev_actions") else None
        specs[name] = ArraySpec(_STEP_DTYPES[name], ("T", "B"), range=rng)
    specs["hidden"] = ArraySpec("<f4", (hidden_shape[0], "B", hidden_shape[1]))
    specs["bootstrap_value"] = ArraySpec("<f4", ("B",))
    return specs


def trajectory_specs(num_actions: int) -> dict[str, ArraySpec]:
    return {"actions": ArraySpec("<i8", ("L",), range=(0, num_actions)), "positions": ArraySpec("<f8", ("P", 3)),
            "yaws": ArraySpec("<f8", ("P",))}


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
                          "P": (2, max_episode_len + 1)})


def actor_expect(run: str, state: dict | None = None) -> Expect:
    kinds: dict = {"control": None, "spec": None}
    if state is not None:
        kinds["weights"] = weights_specs(state)
    return Expect(run, kinds)


def storage_arrays(storage, bootstrap_value) -> dict[str, np.ndarray]:
    """The filled prefix of a nav_common.agent.rollout.RolloutStorage plus the bootstrap value [B] as chunk
    arrays (views of the storage: encode copies them once)."""
    n = storage.step
    arrays = {f"obs/{k}": v[:n] for k, v in storage.obs.items()}
    names = {"log_probs": storage.log_probs, "values": storage.values}
    for f in STEP_FIELDS:
        arrays[f] = names.get(f, getattr(storage, f))[:n]
    arrays["hidden"] = storage.hidden
    bv = bootstrap_value.detach().cpu().numpy() if hasattr(bootstrap_value, "detach") else bootstrap_value
    arrays["bootstrap_value"] = np.asarray(bv, np.float32).reshape(storage.num_envs)
    return arrays


def weights_arrays(state: dict) -> dict[str, np.ndarray]:
    return {f"w/{k}": (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)) for k, v in state.items()}


def weights_from_arrays(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k[2:]: v for k, v in arrays.items() if k.startswith("w/")}
