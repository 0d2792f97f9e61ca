"""The trainer end to end: rollout semantics, determinism, and LEARNING BARS that really train.

The two `test_learning_bar_*` tests train real agents (about 1 + 1 minutes on one core of the 2-core dev box) and
run by default: they are the proof that PPO and BC learn through this code. Deselect them while iterating with
`pytest -m "not learning"`. Budgets and the numbers they reached when tuned (seed 0 is asserted; seeds 1-3
were checked by hand with the same budget):

  PPO, open 4x4 room, goals 1-3 m, 100-step cap, 40x40 depth, GRU-128, 16 envs x 64 steps, 4 epochs,
      lr 1e-3 annealed, 80K env steps (79 updates): held-out success 0.90-0.96 sampled, 0.94-1.0 argmax.
  BC, 50 expert trajectories in one procedural apartment (geodesic 1-8 m), GRU-128, 100 epochs of
      batch 4, lr 2e-3: success 1.0 on those pairs, sampled and argmax.
"""
import numpy as np
import pytest
import torch

from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import EpisodeRules
from nav_common.agent.policy import Policy, PolicyConfig, export_weights
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary
from nav_learner.bc import BCConfig
from nav_common.agent.evaluate import evaluate
from nav_learner.local_trainer import collect_demos, sample_episodes, train_bc, train_ppo
from nav_learner.ppo import PPOConfig
from nav_common.agent.rollout import ActorState, RolloutStorage, collect_rollout
from nav_learner.train_config import TrainConfig

ROOM = "proc://room/0?w=4&d=4"
HW = 40  # the smallest comfortable size for the 3-conv CNN (it needs >= 36)
CAMERA = CameraSpec(HW, HW)


@pytest.fixture(scope="module")
def scenes():
    return SceneLibrary()


@pytest.fixture(scope="module")
def room_pairs(scenes):
    rules = EpisodeRules(max_geodesic=3.0)
    return (sample_episodes(scenes, [ROOM], 100, seed=0, rules=rules, prefix="train"),
            sample_episodes(scenes, [ROOM], 50, seed=1, rules=rules, prefix="held"))


def small_cfg(**kw) -> TrainConfig:
    base = dict(num_envs=2, num_updates=1, scenes=[ROOM], progress=False,
                env=EnvConfig(camera=CAMERA, max_steps=20), policy=PolicyConfig(depth=(HW, HW), hidden=32),
                ppo=PPOConfig(rollout_steps=8, epochs=1))
    return TrainConfig(**{**base, **kw})


# ---- rollout semantics (fast) ------------------------------------------------------------------------------------
class RecordingEnv:
    """Passes steps through and keeps every info dict, so the test can see the final observations."""

    def __init__(self, env):
        self.env, self.num_envs, self.infos = env, env.num_envs, []

    def step(self, actions):
        out = self.env.step(actions)
        self.infos.append(out[4])
        return out


def test_rollout_masks_prev_actions_and_truncation_values(scenes, room_pairs):
    from nav_common.sim.env import PointNavBatchEnv

    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=(HW, HW), hidden=32))
    eps = room_pairs[0][:8]
    rng = np.random.default_rng(0)
    env = RecordingEnv(PointNavBatchEnv(EnvConfig(camera=CAMERA, max_steps=6), 4,
                                        lambda b: eps[rng.integers(len(eps))], scenes))
    state = ActorState.initial(policy, env.env.reset())
    storage = RolloutStorage.like(24, state.obs, state.hidden)
    gen = torch.Generator().manual_seed(0)
    state, bootstrap, ended, _ = collect_rollout(policy, env, storage, state, gen)
    s = storage
    assert s.step == 24 and len(ended) == s.dones.sum()
    assert s.truncated.any() and (s.dones & ~s.truncated).any()  # both kinds of episode end happened
    # habitat's masks: 0 exactly at episode starts; the previous action is stored as 0 there.
    assert (s.masks[0] == 0).all()
    np.testing.assert_array_equal(s.masks[1:] == 0, s.dones[:-1])
    np.testing.assert_array_equal(s.prev_actions[1:], np.where(s.dones[:-1], 0, s.actions[:-1]))
    assert (s.prev_actions[0] == 0).all()
    # Truncation value = V(final obs) continuing the cut episode from its own start (here: inside the rollout).
    for t, b in zip(*np.nonzero(s.truncated)):
        start = max(i for i in range(t + 1) if s.masks[i, b] == 0)
        final = env.infos[t][b]["final_observation"]
        obs = {k: torch.from_numpy(np.concatenate([s.obs[k][start:t + 1, b], final[k][None]]))[:, None]
               for k in s.obs}
        prev = torch.from_numpy(np.append(s.prev_actions[start:t + 1, b], s.actions[t, b]))[:, None]
        masks = torch.from_numpy(np.append(s.masks[start:t + 1, b], 1.0))[:, None]
        with torch.no_grad():
            _, v, _ = policy(obs, prev, masks, policy.initial_hidden(1))
        assert abs(float(v[-1, 0]) - s.truncation_values[t, b]) < 1e-5
    assert (s.truncation_values[~s.truncated] == 0).all()
    # The learner's forward over the whole batch reproduces what the actor sampled from.
    batch = storage.to_batch(bootstrap)
    with torch.no_grad():
        logits, values, _ = policy(batch.obs, batch.prev_actions, batch.masks, batch.hidden)
    logp = torch.log_softmax(logits, -1).gather(-1, batch.actions[..., None])[..., 0]
    torch.testing.assert_close(logp, batch.old_log_probs, atol=1e-5, rtol=0)
    torch.testing.assert_close(values, batch.old_values, atol=1e-5, rtol=0)
    # The next rollout starts where this one stopped: its stored hidden, and V(obs_T) == the bootstrap value.
    hidden_T = state.hidden.clone()
    collect_rollout(policy, env, storage, state, gen)
    np.testing.assert_array_equal(storage.hidden, hidden_T.numpy())
    np.testing.assert_allclose(storage.values[0], bootstrap.numpy(), atol=1e-6)


def test_first_update_is_deterministic(scenes, room_pairs):
    train = room_pairs[0]
    runs = [train_ppo(small_cfg(seed=seed), train, scenes) for seed in (7, 7, 8)]
    (p1, h1), (p2, h2), (p3, _) = runs
    w1, w2, w3 = export_weights(p1), export_weights(p2), export_weights(p3)
    assert all(np.array_equal(w1[k], w2[k]) for k in w1)
    assert not all(np.array_equal(w1[k], w3[k]) for k in w1)
    assert h1[0]["first_ratio_max_abs_dev"] < 1e-5 and h1[0]["env_steps"] == 16
    assert h1[0]["policy_loss"] == h2[0]["policy_loss"]


def test_log_dir_gets_config_and_tensorboard_events(scenes, room_pairs, tmp_path):
    import json

    from nav_common.config import from_dict

    cfg = small_cfg(log_dir=str(tmp_path))
    train_ppo(cfg, room_pairs[0], scenes)
    assert from_dict(TrainConfig, json.loads((tmp_path / "config.json").read_text())) == cfg
    assert list(tmp_path.glob("events.out.tfevents.*"))


def test_evaluate_runs_every_episode_exactly_once(scenes, room_pairs):
    torch.manual_seed(0)
    policy = Policy(PolicyConfig(depth=(HW, HW), hidden=32, critic=False))
    episodes = room_pairs[1][:7]
    summary, per_episode = evaluate(policy, episodes, scenes, EnvConfig(camera=CAMERA, max_steps=15),
                                    num_envs=3, return_episodes=True)
    assert sorted(m["episode_id"] for m in per_episode) == sorted(e.episode_id for e in episodes)
    assert summary["episodes"] == 7 and 0.0 <= summary["success"] <= 1.0
    # Same seed, same evaluation (episode by episode); another seed samples other actions.
    _, again = evaluate(policy, episodes, scenes, EnvConfig(camera=CAMERA, max_steps=15), num_envs=3,
                        return_episodes=True)
    _, other = evaluate(policy, episodes, scenes, EnvConfig(camera=CAMERA, max_steps=15), num_envs=3, seed=1,
                        return_episodes=True)
    assert again == per_episode and other != per_episode


def test_config_mismatch_is_a_clear_error(scenes, room_pairs):
    with pytest.raises(ValueError, match="policy.depth"):
        train_ppo(small_cfg(policy=PolicyConfig(depth=(64, 64))), room_pairs[0], scenes)


# ---- learning bars (slow: ~1 min each) -----------------------------------------------------------------------------
@pytest.mark.learning
def test_learning_bar_ppo_open_room_heldout_pairs(scenes, room_pairs):
    train, held = room_pairs
    seen = {(tuple(e.start_position), tuple(e.goal_position)) for e in train}
    assert not any((tuple(e.start_position), tuple(e.goal_position)) in seen for e in held)
    env = EnvConfig(camera=CAMERA, max_steps=100)
    cfg = TrainConfig(seed=0, num_envs=16, total_env_steps=80_000, anneal_lr=True, scenes=[ROOM], progress=False,
                      env=env, policy=PolicyConfig(depth=(HW, HW), hidden=128),
                      ppo=PPOConfig(rollout_steps=64, epochs=4, num_minibatches=2, lr=1e-3, entropy_coef=0.01,
                                    max_grad_norm=0.5))
    policy, history = train_ppo(cfg, train, scenes)
    sampled = evaluate(policy, held, scenes, env, deterministic=False, seed=0)
    greedy = evaluate(policy, held, scenes, env, deterministic=True, seed=0)
    print(f"PPO {history[-1]['env_steps']} env steps / {len(history)} updates: held-out success "
          f"{sampled['success']:.2f} (SPL {sampled['spl']:.2f}) sampled, {greedy['success']:.2f} argmax")
    assert sampled["success"] >= 0.8, sampled
    assert greedy["success"] >= 0.8, greedy


@pytest.mark.learning
def test_learning_bar_bc_memorises_expert_trajectories(scenes):
    scene = "proc://train/0?seed=0"
    env = EnvConfig(camera=CAMERA)
    episodes = sample_episodes(scenes, [scene], 50, seed=0, rules=EpisodeRules(max_geodesic=8.0), prefix="bc")
    demos = collect_demos(episodes, scenes, env)
    assert all(d["actions"][-1] == 0 for d in demos)  # every expert trajectory ends with STOP
    cfg = TrainConfig(algo="bc", seed=0, scenes=[scene], progress=False, env=env,
                      policy=PolicyConfig(depth=(HW, HW), hidden=128, critic=False),
                      bc=BCConfig(lr=2e-3, epochs=100, batch_size=4, max_grad_norm=1.0))
    policy, history = train_bc(cfg, demos, scenes)
    sampled = evaluate(policy, episodes, scenes, env, deterministic=False, seed=0)
    greedy = evaluate(policy, episodes, scenes, env, deterministic=True, seed=0)
    print(f"BC {len(demos)} demos ({sum(len(d['actions']) for d in demos)} steps), {len(history)} epochs: "
          f"train-pair success {sampled['success']:.2f} sampled, {greedy['success']:.2f} argmax; "
          f"final loss {history[-1]['loss']:.4f}")
    assert sampled["success"] >= 0.95, sampled  # the paper samples actions at evaluation
    assert greedy["success"] >= 0.95, greedy
