"""The trainer end to end: rollout semantics, determinism, and the walled room the LEARNING BARS train in
(tests/agent/test_learning_ppo_bar.py, tests/agent/test_learning_bc_bar.py; their helpers live here).

The walled room: `proc://room/3?w=6&d=4&wall=1`, an inner wall with one 0.8 m doorway. Held-out pairs start and
end on opposite sides, their straight line blocked (geodesic / Euclidean >= 1.3). A blind controller that heads
for the goal solves the open room (the old bar's room) and fails here (open room 1.00, walled room 0.00): a
policy must see the doorway. The bars' budgets and the numbers they reached are in the bar files.
"""
from dataclasses import fields

import numpy as np
import pytest
import torch

from nav_common.data.splits import PairIndex
from nav_common.sim.env import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT, EnvConfig
from nav_common.sim.episode import EpisodeRules
from nav_common.sim.geodesic import DistanceField
from nav_common.agent.policy import Policy, PolicyConfig, export_weights
from nav_common.sim.render import CameraSpec
from nav_common.sim.scenes import SceneLibrary
from nav_common.agent.evaluate import evaluate
from nav_learner.local_trainer import sample_episodes, train_ppo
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


# ---- the walled room and its baselines (the bars: test_learning_ppo_bar.py, test_learning_bc_bar.py) ------------
WALLED = "proc://room/3?w=6&d=4&wall=1"  # two 3 x 4 m halves; the inner wall's 0.8 m doorway is at z = -1.1
MIN_DETOUR = 1.3  # held-out pairs: geodesic / Euclidean distance at least this (the straight line hits the wall)
BLIND_MAX = 0.1  # the blind controller's success on the held-out pairs must stay at or below this


def bar_env(max_steps: int = 100) -> EnvConfig:
    """Every env setting the bars were tuned with, spelled out so that a changed default elsewhere cannot move
    them. (The room is closed: no depth ray ever misses, so the no-hit depth convention does not matter.)"""
    return EnvConfig(camera=CameraSpec(HW, HW), forward_step=0.25, turn_angle=10.0, sliding=True,
                     success_distance=0.2, max_steps=max_steps, max_collisions=200, success_reward=2.5,
                     slack_reward=-1e-4)


def bar_policy(critic: bool) -> PolicyConfig:
    return PolicyConfig(depth=(HW, HW), rgb=False, encoder="cnn", hidden=128, rnn="gru", rnn_layers=1,
                        critic=critic, visual_features=256, goal_features=32, action_features=32)


def bar_ppo() -> PPOConfig:
    """All PPO settings explicit; ones other branches add are pinned when present (current behaviour)."""
    known = {f.name for f in fields(PPOConfig)}
    extra = {k: v for k, v in {"bootstrap_truncation": True}.items() if k in known}
    return PPOConfig(rollout_steps=64, epochs=2, num_minibatches=4, clip=0.2, lr=1e-3, adam_eps=1e-5,
                     entropy_coef=0.01, value_coef=0.5, max_grad_norm=0.5, gamma=0.99, gae_lambda=0.95,
                     clipped_value_loss=True, normalize_advantages=True, **extra)


def euclid(ep) -> float:
    return float(np.hypot(*np.subtract(ep.start_position, ep.goal_position)[[0, 2]]))


def detour(ep, grid) -> float:
    """Geodesic / Euclidean start-goal distance, the geodesic recomputed from the grid (not the stored value)."""
    return float(DistanceField(grid, np.asarray(ep.goal_position)).distance(np.asarray(ep.start_position))) / euclid(ep)


class GoalHeadingController:
    """The blind baseline: turn towards the goal, walk straight at it, STOP within 0.18 m (success needs a
    geodesic < 0.2 m). It reads neither depth nor memory, yet solves an open room (below), so a bar it passes
    does not show sight."""

    def initial_hidden(self, n: int) -> torch.Tensor:
        return torch.zeros(1, n, 1)

    def __call__(self, obs, prev_actions, masks, hidden):
        """The evaluator's policy interface, time-major [1, N]: logits that put all the mass on the rule's action
        (exp(-1e4) is 0 in float32, so sampled and greedy actions agree)."""
        rho, angle = obs["pointgoal_with_gps_compass"][0].unbind(-1)  # angle > 0: the goal is to the left
        turn = torch.where(angle > 0, TURN_LEFT, TURN_RIGHT)
        actions = torch.where(rho < 0.18, STOP, torch.where(angle.abs() > np.radians(5.0), turn, MOVE_FORWARD))
        logits = torch.nn.functional.one_hot(actions.long(), 4).float() * 1e4
        return logits[None], None, hidden


class ZeroDepth:
    """A policy whose depth input is all zeros: sight ablated at evaluation."""

    def __init__(self, policy: Policy):
        self.policy = policy

    def initial_hidden(self, n: int) -> torch.Tensor:
        return self.policy.initial_hidden(n)

    def __call__(self, obs, *args):
        return self.policy({**obs, "depth": torch.zeros_like(obs["depth"])}, *args)


@pytest.fixture(scope="module")
def walled_pairs(scenes):
    """200 training pairs by habitat's rules; 50 held-out pairs across the wall, none within 0.1 m (at both
    ends) of a training pair, whose straight line the wall blocks (detour >= MIN_DETOUR)."""
    train = sample_episodes(scenes, [WALLED], 200, seed=0, prefix="train")
    index = PairIndex()
    for ep in train:
        index.add(ep.scene_id, ep.start_position, ep.goal_position)
    candidates = sample_episodes(scenes, [WALLED], 200, seed=1, prefix="held")
    held = [ep for ep in candidates if np.sign(ep.start_position[0]) != np.sign(ep.goal_position[0])
            and ep.geodesic_distance >= MIN_DETOUR * euclid(ep)
            and index.find(ep.scene_id, ep.start_position, ep.goal_position) is None][:50]
    assert len(held) == 50
    return train, held


def test_blind_controller_solves_the_open_room_but_not_the_walled_one(scenes, room_pairs, walled_pairs):
    held = walled_pairs[1]
    assert all(np.sign(e.start_position[0]) != np.sign(e.goal_position[0]) for e in held)
    grid = scenes.get(WALLED).grid
    assert min(detour(e, grid) for e in held) >= MIN_DETOUR - 0.05  # recomputed: the stored geodesics hold
    open_room = evaluate(GoalHeadingController(), room_pairs[1], scenes, bar_env())
    walled = evaluate(GoalHeadingController(), held, scenes, bar_env())
    print(f"blind controller: open-room held-out success {open_room['success']:.2f}, walled {walled['success']:.2f}")
    assert open_room["success"] >= 0.9 and walled["success"] <= BLIND_MAX
