"""What an actor needs to know about a run, served by the learner on nav/<run>/spec.

Actors never import nav_learner: the learner turns its TrainConfig into a RunSpec (configs of the env and
the policy, rollout length, envs per worker, seed) plus the training episodes, and every actor fetches that
one message when it starts. So actors always run the learner's episodes, camera and network, and a config
mismatch cannot happen.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from nav_common.agent.policy import PolicyConfig
from nav_common.config import from_dict, to_dict
from nav_common.data.dataset import episode_from_json, episode_to_json
from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import Episode
from nav_common.transport.wire import Message, encode


@dataclass
class RunSpec:
    run: str
    algo: Literal["ppo", "bc"] = "ppo"
    seed: int = 0  # a worker seeds its action sampling and episode draws with (seed, its id, its join entropy)
    num_envs: int = 8  # B envs per worker
    rollout_steps: int = 128  # T
    scene_dir: str | None = None
    env: EnvConfig = field(default_factory=EnvConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)


def spec_meta(spec: RunSpec, episodes: list[Episode], incarnation: str) -> dict:
    """What every spec reply carries (built once: the episodes' json is the bulk of it)."""
    return {"spec": to_dict(spec), "episodes": [episode_to_json(e) for e in episodes], "incarnation": incarnation}


def encode_spec(spec: RunSpec, episodes: list[Episode] | None, incarnation: str, entropy: int = 0,
                meta: dict | None = None) -> bytes:
    """One worker's spec reply: the run spec, the episodes, and `entropy` for this join's random streams
    (nav_learner.join). `meta`: spec_meta's dict, when the caller built it already."""
    meta = meta if meta is not None else spec_meta(spec, episodes or [], incarnation)
    return encode("spec", spec.run, "learner", 0, 0, meta={**meta, "entropy": int(entropy)})


def refusal(run: str, text: str) -> bytes:
    """A spec reply that refuses the join, saying why in one line."""
    return encode("spec", run, "learner", 0, 0, meta={"refused": text})


def worker_seeds(seed: int, worker_id: str, entropy: int) -> tuple[np.random.Generator, int]:
    """A worker's episode-draw generator and its action-sampling torch seed: from the run seed, its unique id
    and the learner's join entropy, never from its index (every host starts its workers at index 0)."""
    ss = np.random.SeedSequence([seed, zlib.crc32(worker_id.encode()), entropy])
    episodes, actions = ss.spawn(2)
    return np.random.default_rng(episodes), int(actions.generate_state(1, np.uint64)[0] >> np.uint64(1))


def decode_spec(msg: Message) -> tuple[RunSpec, list[Episode]]:
    spec = from_dict(RunSpec, msg.meta["spec"])
    return spec, [episode_from_json(d, f"spec episode {i}") for i, d in enumerate(msg.meta["episodes"])]


def plain_metrics(d: dict) -> dict:
    """An episode-metrics dict with numpy scalars turned into Python numbers (msgpack-able)."""
    out = {}
    for k, v in d.items():
        if hasattr(v, "item"):
            v = v.item()
        if isinstance(v, (bool, int, float, str)) or v is None:
            out[k] = v
    return out
