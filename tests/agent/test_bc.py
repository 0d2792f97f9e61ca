"""Behavior cloning: padding/masks, memory through the RNN on a cue task, loss decreases on a fixed batch."""
import numpy as np
import torch

from nav_common.agent.policy import Policy, PolicyConfig
from nav_learner.bc import BCConfig, bc_loss, bc_update, iterate_minibatches, pad_trajectories
from nav_learner.ppo import make_optimizer

torch.set_num_threads(1)

HW = (40, 40)


def make_policy(seed=0, rnn="gru", hidden=64):
    torch.manual_seed(seed)
    return Policy(PolicyConfig(depth=HW, hidden=hidden, rnn=rnn, critic=False))


def random_trajectory(rng, length):
    return {"obs": {"depth": rng.random((length, *HW, 1), dtype=np.float32),
                    "pointgoal": rng.standard_normal((length, 2)).astype(np.float32)},
            "actions": rng.integers(0, 4, length)}


def test_pad_trajectories_layout():
    rng = np.random.default_rng(0)
    trajs = [random_trajectory(rng, n) for n in (3, 5, 1)]
    b = pad_trajectories(trajs)
    assert b.obs["depth"].shape == (5, 3, *HW, 1) and b.obs["pointgoal"].shape == (5, 3, 2)
    assert b.actions.shape == b.prev_actions.shape == b.masks.shape == b.valid.shape == (5, 3)
    assert b.lengths.tolist() == [3, 5, 1]
    assert b.valid.T.tolist() == [[1, 1, 1, 0, 0], [1, 1, 1, 1, 1], [1, 0, 0, 0, 0]]
    assert (b.masks[0] == 0).all() and (b.masks[1:] == 1).all()
    for n, tr in enumerate(trajs):
        L = len(tr["actions"])
        assert b.actions[:L, n].tolist() == tr["actions"].tolist()
        assert b.prev_actions[0, n] == 0 and b.prev_actions[1:L, n].tolist() == tr["actions"][:-1].tolist()
        np.testing.assert_array_equal(b.obs["depth"][:L, n].numpy(), tr["obs"]["depth"])
        assert (b.obs["depth"][L:, n] == 0).all() and (b.actions[L:, n] == 0).all()
    assert b.obs["depth"].dtype == torch.float32 and b.actions.dtype == torch.int64


def test_padding_does_not_change_loss():
    """The loss of a padded batch is the step-weighted mean of the per-trajectory losses."""
    rng = np.random.default_rng(1)
    trajs = [random_trajectory(rng, n) for n in (4, 9)]
    policy = make_policy()
    with torch.no_grad():
        joint, _ = bc_loss(policy, pad_trajectories(trajs))
        singles = [float(bc_loss(policy, pad_trajectories([t]))[0]) for t in trajs]
    assert abs(float(joint) - (4 * singles[0] + 9 * singles[1]) / 13) < 1e-5


def cue_trajectory(rng, length):
    """t = 0 shows a cue c (in the goal angle) and the expert answers c; middle steps show a random instruction
    and the expert follows it; the last step is a query with an uninformative observation where the expert must
    answer c again. The previous action at the query step is a random instruction, so only the RNN's memory of
    t = 0 can solve it."""
    cue = int(rng.integers(0, 4))
    instr = rng.integers(0, 4, length - 2)
    actions = np.concatenate([[cue], instr, [cue]])
    flag = np.concatenate([[1.0], np.full(length - 2, 2.0), [3.0]])  # "rho" says which kind of step
    angle = np.concatenate([[cue], instr, [0]]) * (np.pi / 2)
    return {"obs": {"depth": np.zeros((length, *HW, 1), dtype=np.float32),
                    "pointgoal": np.stack([flag, angle], -1).astype(np.float32)},
            "actions": actions}


def query_accuracy(policy, trajs):
    b = pad_trajectories(trajs)
    with torch.no_grad():
        logits, _, _ = policy(b.obs, b.prev_actions, b.masks, policy.initial_hidden(len(trajs)))
    last = b.lengths - 1
    pred = logits[last, torch.arange(len(trajs))].argmax(-1)
    return float((pred == b.actions[last, torch.arange(len(trajs))]).float().mean())


def test_bc_learns_memory_task():
    rng = np.random.default_rng(0)
    train = [cue_trajectory(rng, int(rng.integers(3, 11))) for _ in range(256)]
    test = [cue_trajectory(rng, int(rng.integers(3, 11))) for _ in range(256)]
    policy = make_policy()
    cfg = BCConfig(lr=3e-3, batch_size=32)  # default grad clip 0.2
    opt = make_optimizer(policy, lr=cfg.lr, eps=cfg.adam_eps)
    updates, metrics = 0, {}
    while updates < 400:
        for batch in iterate_minibatches(train, cfg.batch_size, rng):
            metrics = bc_update(policy, opt, batch, cfg)
            updates += 1
        if updates >= 80 and query_accuracy(policy, test) > 0.97:
            break
    acc_query = query_accuracy(policy, test)
    with torch.no_grad():
        _, m = bc_loss(policy, pad_trajectories(test))
    assert acc_query > 0.95, (updates, acc_query)  # only memory solves the query step (chance: 0.25)
    assert float(m["accuracy"]) > 0.95, (updates, m)
    assert set(metrics) == {"loss", "accuracy", "entropy", "grad_norm"}


def test_loss_decreases_on_fixed_batch():
    rng = np.random.default_rng(2)
    batch = pad_trajectories([random_trajectory(rng, int(n)) for n in rng.integers(2, 12, 8)])
    policy = make_policy(rnn="lstm", hidden=32)
    cfg = BCConfig()
    opt = make_optimizer(policy, lr=1e-3, eps=cfg.adam_eps)
    losses = [bc_update(policy, opt, batch, cfg)["loss"] for _ in range(30)]
    assert losses[-1] < losses[0] - 0.3, losses


def test_iterate_minibatches_shuffles_and_covers():
    rng = np.random.default_rng(3)
    trajs = [random_trajectory(rng, 2) for _ in range(10)]
    for i, t in enumerate(trajs):
        t["actions"] = np.array([i % 4, i // 4])  # identifies the trajectory
    orders = []
    for _ in range(2):
        seen = []
        for b in iterate_minibatches(trajs, 4, rng):
            assert b.actions.shape[1] <= 4
            seen += (b.actions[0] + 4 * b.actions[1]).tolist()
        assert sorted(seen) == list(range(10))
        orders.append(seen)
    assert orders[0] != orders[1]


def test_bc_assignments_at_8000_episodes_survive_a_hang_a_loss_and_a_leave():
    """nav_learner.assignments at the paper's 8,000 episodes, simulated clock: 16 workers with a window of 8;
    w3 hangs (never delivers), w5's first trajectory is lost, w7 leaves after 50 deliveries. Every episode is
    delivered exactly once; the hung and lost ones by the deadline's reassignment. Old bc_service: reassigned
    only on a leave (a hang wedged collection for ever) and rebuilt the pending list on every message."""
    from nav_learner.assignments import Assignments

    ids = [f"e{i}" for i in range(8000)]
    plan = Assignments(ids, window=8, timeout_s=None, first_s=30.0)
    workers = [f"w{i}" for i in range(16)]
    live, now, delivered, lost = set(workers), 0.0, [], {"w5": 1}
    outbox = {w: [] for w in workers}
    count = {w: 0 for w in workers}
    while not plan.complete():
        assert now < 1e5, f"stuck at {len(plan.done)} of 8000"
        now += 0.05
        plan.overdue(now)
        for w in sorted(live):
            outbox[w] += plan.top_up(w, now)
        for w in sorted(live):
            if w == "w3" or not outbox[w]:
                continue  # hung: holds its episodes, sends nothing
            e = outbox[w].pop(0)
            if lost.get(w):
                lost[w] -= 1
                continue
            if plan.deliver(w, e, now):
                delivered.append(e)
            count[w] += 1
            if w == "w7" and count[w] == 50:
                live.discard(w)
                plan.release(w)
    assert sorted(delivered) == sorted(ids) and len(delivered) == 8000
    assert plan.reassigned >= 9 and "w3" in plan.silent  # w3's window and w5's lost one went to others
    assert 10.0 < plan.deadline_s() < 11.0  # auto: 10 s + 3x the median 0.05 s per delivery


def test_bc_assignments_a_late_delivery_of_a_reassigned_episode_is_a_duplicate():
    from nav_learner.assignments import Assignments

    plan = Assignments(["a", "b"], window=2, timeout_s=5.0)
    assert plan.top_up("w0", 0.0) == ["a", "b"]
    assert plan.overdue(6.0) == ["w0"] and plan.top_up("w0", 6.0) == []  # silent: nothing new
    assert plan.top_up("w1", 6.0) == ["a", "b"]
    assert plan.deliver("w1", "a", 7.0) and not plan.deliver("w0", "a", 7.5) and plan.duplicates == 1
    assert plan.deliver("w0", "b", 8.0) and plan.complete() and "w0" not in plan.silent  # back once it delivers
