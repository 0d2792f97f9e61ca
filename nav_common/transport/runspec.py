"""What an actor needs to know about a run, served by the learner on nav/<run>/spec.

Actors never import nav_learner: the learner turns its TrainConfig into a RunSpec (configs of the env and
the policy, rollout length, envs per worker, seed) plus the training episodes, and every actor fetches that
one message when it starts. So actors always run the learner's episodes, camera and network, and a config
mismatch cannot happen.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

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
    seed: int = 0  # worker i seeds its action sampling and episode draws with (seed, i)
    num_envs: int = 8  # B envs per worker
    rollout_steps: int = 128  # T
    scene_dir: str | None = None
    env: EnvConfig = field(default_factory=EnvConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)


def encode_spec(spec: RunSpec, episodes: list[Episode], incarnation: str) -> bytes:
    return encode("spec", spec.run, "learner", 0, 0, meta={
        "spec": to_dict(spec), "episodes": [episode_to_json(e) for e in episodes], "incarnation": incarnation})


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
