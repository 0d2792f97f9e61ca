"""uint8 / float16 depth on the wire: quantised once, seen identically by actor, learner and evaluator, so PPO's
first ratio stays 1 through the real chunk encode -> decode -> assemble path, with 4x / 2x smaller depth."""
import numpy as np
import pytest
import torch

from nav_common.agent import depth_codec
from nav_common.agent.policy import Policy, PolicyConfig
from nav_common.agent.rollout import ActorState, RolloutStorage, collect_rollout
from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import EpisodeRules
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary
from nav_common.transport.messages import learner_expect, obs_spec_of, storage_arrays
from nav_common.transport.wire import decode, encode
from nav_learner.gather import assemble
from nav_learner.local_trainer import sample_episodes
from nav_learner.ppo import PPOConfig, make_optimizer, ppo_update

torch.set_num_threads(1)
RATIO_TOL = 1e-5  # float32 rounding of the same network on the same inputs (as tests/service/test_service.py)


def test_quantisation_error_and_one_decoding_for_every_input():
    d = torch.rand(10_000, generator=torch.Generator().manual_seed(0))
    d[:3] = torch.tensor([0.0, 1.0, 0.5 / 255])
    u8, f16 = depth_codec.to_float(d, "uint8"), depth_codec.to_float(d, "float16")
    assert float((u8 - d).abs().max()) <= 0.5 / 255 + 1e-7  # half a quantisation step
    assert float(((f16 - d).abs() / d.clamp(min=1e-3)).max()) <= 2 ** -11  # float16's relative rounding
    assert depth_codec.quantize(d, "uint8").dtype == torch.uint8
    for name in depth_codec.DEPTH_DTYPES:
        # Float depth (evaluator, local trainer) and wire bytes (learner) decode to the very same floats.
        q = depth_codec.quantize(d, name)
        assert torch.equal(depth_codec.to_float(q, name), depth_codec.to_float(d, name))
    assert torch.equal(depth_codec.to_float(d, "float32"), d)
    with pytest.raises(ValueError, match="depth_dtype 'int4'"):
        PolicyConfig(depth_dtype="int4").check()


def _chunk(depth_dtype: str, seed: int = 0):
    scenes = SceneLibrary()
    episodes = sample_episodes(scenes, ["proc://room/0?w=4&d=4"], 20, 0, EpisodeRules())
    rng = np.random.default_rng(seed)
    env = PointNavBatchEnv(EnvConfig(camera=CameraSpec(32, 32), max_steps=20), 4,
                           lambda b: episodes[int(rng.integers(len(episodes)))], scenes)
    torch.manual_seed(seed)
    policy = Policy(PolicyConfig(depth=(32, 32), hidden=32, depth_dtype=depth_dtype))
    state = ActorState.initial(policy, env.reset())
    storage = RolloutStorage.like(16, state.obs, state.hidden)
    _, boot, _, _ = collect_rollout(policy, env, storage, state, torch.Generator().manual_seed(seed))
    buf = encode("chunk", "r", "w0", 0, 0, storage_arrays(storage, boot), {"steps": 16})
    return policy, storage, buf


@pytest.mark.parametrize("depth_dtype,wire", [("uint8", np.uint8), ("float16", np.float16)])
def test_quantised_chunk_keeps_first_ratio_one_through_encode_decode(depth_dtype, wire):
    policy, storage, buf = _chunk(depth_dtype)
    assert storage.obs["depth"].dtype == wire  # stored and sent as acted on
    _, _, buf32 = _chunk("float32")
    depth_bytes = 16 * 4 * 32 * 32 * 4  # T x B x H x W float32
    saved = depth_bytes * (1 - np.dtype(wire).itemsize / 4)
    assert len(buf32) - len(buf) == pytest.approx(saved, abs=64 * 2)  # the depth shrinks, nothing else changes

    expect = learner_expect("r", obs_spec_of((32, 32), False, depth_dtype), (1, 32), 4, 16, 8, 100)
    msg = decode(buf, expect)
    batch = assemble([msg], 16)
    assert batch.obs["depth"].dtype == torch.from_numpy(np.zeros(1, wire)).dtype
    m = ppo_update(policy, make_optimizer(policy), batch, PPOConfig(epochs=1, num_minibatches=1),
                   torch.Generator().manual_seed(0))
    assert m["first_ratio_max_abs_dev"] < RATIO_TOL
    # A learner expecting float32 depth refuses the chunk with one reason, instead of misreading bytes.
    with pytest.raises(ValueError, match="dtype"):
        decode(buf, learner_expect("r", obs_spec_of((32, 32), False), (1, 32), 4, 16, 8, 100))
