"""The learner's barrier (nav_learner.gather.Gather), pure: which chunk is used, held over, or dropped, and
when the barrier is complete. Policy lag 1 is where a barrier can wait for a chunk that never comes."""
import numpy as np

from nav_common.transport.wire import Message
from nav_learner.gather import Gather


def chunk(worker: str, version: int, kind: str = "chunk") -> Message:
    return Message(kind, "r", worker, version, 0, {}, {"actions": np.zeros((4, 2), np.int64)})


def test_lag0_uses_its_version_once_and_drops_the_rest_by_reason():
    g = Gather(3, {"w0", "w1"}, 4)
    assert g.add("w0", chunk("w0", 3)) == "ok"
    assert g.add("w0", chunk("w0", 3)) == "duplicate"
    assert g.add("w1", chunk("w1", 2)) == "stale"
    assert g.add("w1", chunk("w1", 4)) == "stale"  # lag 0 keeps nothing for later
    assert g.add("w1", chunk("w1", 3, kind="trajectory")) == "kind"
    assert not g.complete() and g.expected == {"w0", "w1"}
    assert g.add("w1", chunk("w1", 3)) == "ok" and g.complete()


def test_lag1_a_worker_that_sent_the_next_version_is_not_waited_for():
    """Lag 1, update wants version 4, next wants 5. w1 sends 5 (it joined with weights 5, or its version-4 chunk
    was lost): its chunks come in order, so it can never send 4 -- the barrier completes without it, and its
    chunk is held for the next gather. Before this rule the barrier waited for w1 while w1 waited for weights."""
    g = Gather(4, {"w0", "w1"}, 4, next_version=5)
    assert g.add("w1", chunk("w1", 5)) == "ahead"
    assert g.expected == {"w0"} and not g.complete()
    assert g.add("w0", chunk("w0", 4)) == "ok" and g.complete()
    assert sorted(g.chunks) == ["w0"]


def test_lag1_first_version_is_trained_twice_and_a_second_chunk_does_not_leave():
    """The learner's first version is wanted by two gathers (version == next_version): a worker's second
    chunk of it is held over, and the worker still counts for this gather until its first one comes."""
    g = Gather(0, {"w0", "w1"}, 4, next_version=0)
    assert g.add("w0", chunk("w0", 0)) == "ok"
    assert g.add("w0", chunk("w0", 0)) == "ahead"
    assert g.expected == {"w0", "w1"} and not g.complete()
    assert g.add("w1", chunk("w1", 0)) == "ok" and g.complete()


def test_preemption_fires_once_at_the_fraction_of_the_expected_set():
    g = Gather(1, {"w0", "w1", "w2", "w3", "w4"}, 8)
    assert g.min_steps == 2
    for w in ("w0", "w1"):
        g.add(w, chunk(w, 1))
    assert not g.should_preempt()  # 2 of 5 < 60 %
    g.add("w2", chunk("w2", 1))
    assert g.should_preempt()
    g.preempted = True
    assert not g.should_preempt()
    g.leave("w3")
    g.leave("w4")
    assert g.complete()


def test_chunks_through_the_wire_and_assemble_train_like_to_batch():
    """Two workers' rollouts: (a) their storages joined along envs -> to_batch -> ppo_update (what one process
    with both workers' envs would train on), (b) each encoded as a chunk, decoded, assemble -> ppo_update.
    The same generator, the same start weights: the same weights after the update, to float32 rounding."""
    import copy

    import torch

    from nav_common.agent.policy import Policy, PolicyConfig
    from nav_common.agent.rollout import ActorState, RolloutStorage, collect_rollout
    from nav_common.sim.env import EnvConfig, PointNavBatchEnv
    from nav_common.sim.render import CameraSpec
    from nav_common.sim.scenes import SceneLibrary
    from nav_common.transport.messages import learner_expect, obs_spec_of, storage_arrays
    from nav_common.transport.wire import decode, encode
    from nav_learner.episodes import sample_episodes
    from nav_learner.gather import assemble
    from nav_learner.ppo import PPOConfig, make_optimizer, ppo_update

    T, B, HW = 8, 2, 40
    scenes = SceneLibrary()
    eps = sample_episodes(scenes, ["proc://room/0?w=4&d=4"], 4, seed=0)
    env_cfg = EnvConfig(camera=CameraSpec(HW, HW), max_steps=5)  # episodes end inside the rollout
    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=(HW, HW), hidden=32))
    parts = []
    for w in range(2):
        rng = np.random.default_rng(w)
        env = PointNavBatchEnv(env_cfg, B, lambda b, rng=rng: eps[int(rng.integers(len(eps)))], scenes)
        state = ActorState.initial(policy, env.reset())
        st = RolloutStorage.like(T, state.obs, state.hidden)
        _, boot, _, _ = collect_rollout(policy, env, st, state, torch.Generator().manual_seed(w))
        parts.append((st, boot))
    cfg = PPOConfig(rollout_steps=T, epochs=2, num_minibatches=2)
    # (a) one storage of 2B envs, the two rollouts side by side
    both = RolloutStorage.like(T, {k: np.concatenate([p[0].obs[k][0] for p in parts]) for k in parts[0][0].obs},
                               torch.cat([torch.from_numpy(np.asarray(p[0].hidden)) for p in parts], 1))
    for name in vars(both):
        a0, a1 = getattr(parts[0][0], name), getattr(parts[1][0], name)
        if isinstance(a0, np.ndarray) and a0.ndim >= 2 and a0.shape[1] == B:
            setattr(both, name, np.concatenate([a0, a1], axis=1))
        elif isinstance(a0, dict):
            setattr(both, name, {k: np.concatenate([a0[k], a1[k]], axis=1) for k in a0})
    both.step = T
    ref = copy.deepcopy(policy)
    ppo_update(ref, make_optimizer(ref, cfg.lr, cfg.adam_eps), both.to_batch(np.concatenate([p[1] for p in parts])),
               cfg, torch.Generator().manual_seed(5))
    # (b) through the wire
    expect = learner_expect("r", obs_spec_of((HW, HW), False), (1, 32), 4, T, 64, 100)
    chunks = [decode(encode("chunk", "r", f"w{w}", 0, 0, storage_arrays(st, boot)), expect)
              for w, (st, boot) in enumerate(parts)]
    got = copy.deepcopy(policy)
    ppo_update(got, make_optimizer(got, cfg.lr, cfg.adam_eps), assemble(chunks, T), cfg,
               torch.Generator().manual_seed(5))
    diffs = [float((a - b).abs().max()) for a, b in zip(ref.state_dict().values(), got.state_dict().values())]
    moved = max(float((a - b).abs().max()) for a, b in zip(ref.state_dict().values(), policy.state_dict().values()))
    assert max(diffs) <= 1e-5 and moved > 1e-4, (max(diffs), moved)
