"""Single-process trainer: PPO or BC with the same pure functions the distributed learner uses, no transport.

PPO, one update:   B envs in this process --Policy.act--> RolloutStorage (T x B) --to_batch--> ppo_update
BC, one epoch:     the fixed expert trajectories, shuffled into minibatches --> bc_update
Evaluation:        every episode of a list exactly once, actions sampled by default (the paper's protocol).

Determinism: the network init (torch.manual_seed), action sampling (a torch.Generator), the episode order (a
numpy Generator) and the minibatch order (another torch.Generator) all derive from cfg.seed, so the same seed
gives the same weights after an update on the same machine.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from nav_common.cli.errors import run_cli
from nav_common.cli.flags import Parser
from nav_common.config import to_dict, add_dataclass_args, config_from_args
from nav_common.sim.env import EnvConfig, PointNavBatchEnv
from nav_common.sim.episode import Episode
from nav_common.errors import DatasetError
from nav_common.data.splits import PairIndex
from nav_common.data.dataset import read_episodes_file, read_split, split_path
from nav_common.data.demos import DemoObservations, Trajectories, build_trajectories, hindsight_relabel
from nav_common.agent.checkpoint import checkpoint_path, save_checkpoint
from nav_common.agent.policy import Policy
from nav_common.sim.scenes import SceneLibrary
from nav_learner.bc import bc_update, iterate_minibatches
from nav_learner.ppo import make_optimizer, ppo_update
from nav_common.agent.evaluate import evaluate
from nav_common.agent.rollout import ActorState, RolloutStorage, collect_rollout
from nav_learner.train_config import TrainConfig
from nav_learner.episodes import sample_episodes, uniform_source  # noqa: F401 (moved; importers of this module)
from nav_learner.policy_init import make_policy, process_settings
from nav_learner.train_log import Logger, episode_stats as _episode_stats  # noqa: F401
from nav_common.data.fields import open_field_store


def _periodic_eval(cfg: TrainConfig, log: Logger, k: int, step: int, policy, episodes, scenes) -> None:
    """Evaluate every cfg.eval.every_updates updates (PPO) or epochs (BC) when eval episodes were given."""
    if episodes and scenes is not None and cfg.eval.every_updates and k % cfg.eval.every_updates == 0:
        log.log(step, evaluate(policy, episodes, scenes, cfg.env, cfg.eval.deterministic, cfg.eval.seed,
                               cfg.eval.num_envs), prefix="eval")


# ---- PPO ---------------------------------------------------------------------------------------------------------
def train_ppo(cfg: TrainConfig, episodes: list[Episode], scenes: SceneLibrary,
              on_update: Callable[[int, dict, Policy], None] | None = None,
              eval_episodes: list[Episode] | None = None, fields=None) -> tuple[Policy, list[dict]]:
    """cfg.updates() synchronous PPO updates on B = cfg.num_envs envs fed uniformly from `episodes`.
    Returns the policy and one metrics dict per update (PPO losses, episodes ended in that rollout, SPS).
    `fields`: a dataset's goal-field store for the env (see _field_store), None: the env's own cache."""
    cfg.check()
    process_settings(cfg)
    policy = make_policy(cfg, critic=True)
    optimizer = make_optimizer(policy, cfg.ppo.lr, cfg.ppo.adam_eps)
    act_gen = torch.Generator().manual_seed(cfg.seed)
    mb_gen = torch.Generator().manual_seed(cfg.seed + 1)
    env = PointNavBatchEnv(cfg.env, cfg.num_envs, uniform_source(episodes, np.random.default_rng(cfg.seed)), scenes,
                           fields=fields)
    state = ActorState.initial(policy, env.reset())
    storage = RolloutStorage.like(cfg.ppo.rollout_steps, state.obs, state.hidden)

    n_updates, history, env_steps = cfg.updates(), [], 0
    log = Logger(cfg, n_updates, "ppo")
    try:
        for update in range(1, n_updates + 1):
            if cfg.anneal_lr:
                for g in optimizer.param_groups:
                    g["lr"] = cfg.ppo.lr * (1.0 - (update - 1) / n_updates)
            t0 = time.perf_counter()
            state, bootstrap, ended, returns = collect_rollout(policy, env, storage, state, act_gen)
            t1 = time.perf_counter()
            metrics = ppo_update(policy, optimizer, storage.to_batch(bootstrap), cfg.ppo, mb_gen,
                                 amp=cfg.amp)  # bf16 autocast on CUDA
            t2 = time.perf_counter()
            env_steps += storage.step * cfg.num_envs
            row = {"update": update, "env_steps": env_steps, **_episode_stats(ended, returns), **metrics,
                   "sps": storage.step * cfg.num_envs / (t2 - t0), "collect_s": t1 - t0, "update_s": t2 - t1}
            history.append(row)
            log.log(env_steps, row)
            _periodic_eval(cfg, log, update, env_steps, policy, eval_episodes, scenes)
            if on_update is not None:
                on_update(update, row, policy)
    finally:
        log.close()
    return policy, history


# ---- BC ----------------------------------------------------------------------------------------------------------
def demo_to_trajectory(demo) -> dict:
    """nav_common.sim.expert.Demo (or a dict already) -> {"obs": {key: [L, ...]}, "actions": [L]} for bc.py."""
    if isinstance(demo, dict):
        return demo
    return {"obs": demo.obs, "actions": np.asarray(demo.actions, np.int64)}


def collect_demos(episodes: list[Episode], scenes: SceneLibrary, env_cfg: EnvConfig,
                  cache_dir: str | Path | None = None) -> DemoObservations:
    """Expert (shortest-path follower) trajectories for `episodes`, stored as poses; their observations (the
    training camera's) are rendered on demand, so the paper's 8,000-16,000 fit in memory. Indexing or
    iterating gives {"obs", "actions"} dicts; train_bc renders a minibatch at a time."""
    return DemoObservations(build_trajectories(episodes, scenes, env_cfg, cache_dir), scenes, env_cfg)


def bc_data(demos, scenes: SceneLibrary | None, env_cfg: EnvConfig, hindsight_seed: int | None = None):
    """What train_bc iterates over: DemoObservations (rendered per minibatch) or a list of trajectory dicts.
    hindsight_seed: relabel the trajectories with hindsight goals first (bc.hindsight, as the service's BC)."""
    if isinstance(demos, DemoObservations):
        if demos.camera != env_cfg.camera:
            raise ValueError(f"train_bc: the demonstrations render with {demos.camera}, "
                             f"cfg.env.camera is {env_cfg.camera}")
        if hindsight_seed is None:
            return demos
        demos, scenes = demos.trajectories, demos.scenes
    if isinstance(demos, Trajectories):
        if scenes is None:
            raise ValueError("train_bc: Trajectories need `scenes` to render their observations")
        if hindsight_seed is not None:
            demos = hindsight_relabel(demos, hindsight_seed)
        return DemoObservations(demos, scenes, env_cfg)
    if hindsight_seed is not None:  # dicts of observations carry no poses and no episode to move the goal of
        raise ValueError("train_bc: --bc.hindsight needs Trajectories or DemoObservations, not trajectory dicts")
    return [demo_to_trajectory(d) for d in demos]


def train_bc(cfg: TrainConfig, demos: list, scenes: SceneLibrary | None = None,
             on_epoch: Callable[[int, dict, Policy], None] | None = None,
             eval_episodes: list[Episode] | None = None) -> tuple[Policy, list[dict]]:
    """cfg.bc.epochs passes over the FIXED set of expert trajectories (the paper's BC), cfg.bc.batch_size
    trajectories per gradient step. `demos`: collect_demos' DemoObservations, Trajectories (+ scenes), or a list
    of trajectory dicts / Demos. Returns the policy (no critic) and one metrics dict per epoch."""
    cfg.check()
    process_settings(cfg)
    trajectories = bc_data(demos, scenes, cfg.env, cfg.seed if cfg.bc.hindsight else None)
    policy = make_policy(cfg, critic=False)
    optimizer = make_optimizer(policy, cfg.bc.lr, cfg.bc.adam_eps)
    rng = np.random.default_rng(cfg.seed)
    history, step = [], 0
    log = Logger(cfg, cfg.bc.epochs, "bc")
    try:
        for epoch in range(1, cfg.bc.epochs + 1):
            t0, sums, n = time.perf_counter(), {}, 0
            for batch in iterate_minibatches(trajectories, cfg.bc.batch_size, rng):
                m = bc_update(policy, optimizer, batch, cfg.bc)
                for k, v in m.items():
                    sums[k] = sums.get(k, 0.0) + v
                n, step = n + 1, step + 1
            row = {"epoch": epoch, "grad_steps": step, **{k: v / n for k, v in sums.items()},
                   "epoch_s": time.perf_counter() - t0}
            history.append(row)
            log.log(epoch, row)
            _periodic_eval(cfg, log, epoch, epoch, policy, eval_episodes, scenes)
            if on_epoch is not None:
                on_epoch(epoch, row, policy)
    finally:
        log.close()
    return policy, history


# ---- command line ------------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> dict:
    """python -m nav_learner.local_trainer [--dataset DIR] [--config run.toml] [--algo bc] [--ppo.lr 1e-3] ...
    Trains on the dataset's train splits (or, without one, cfg.scenes' own pairs), evaluates each eval split,
    prints one line per split and writes config.json, checkpoints/ckpt-<update>.pt and eval.json
    to cfg.log_dir."""

    parser = Parser(prog="python -m nav_learner.local_trainer",
                    description="Train PPO or BC in one process (no transport).")
    parser.add_argument("--config", help="JSON or TOML file of TrainConfig fields (flags override it)")
    add_dataclass_args(parser, TrainConfig)
    try:
        cfg = config_from_args(TrainConfig, parser.parse_args(argv)).check()
    except ValueError as e:  # a bad value, file or combination of settings: a usage error
        parser.error(str(e))
    return _run(cfg)  # bad scenes, episodes or files raise SceneError / EpisodeError / DatasetError: see cli()


def cli(argv: list[str] | None = None) -> int:
    """`python -m nav_learner.local_trainer`: errors are one line (nav_common.cli.errors: 2 bad input, 1 internal)."""
    return run_cli(main, argv, prog="python -m nav_learner.local_trainer")


# ---- the protocol: what to train on, what to evaluate ------------------------------------------------------------
def _field_store(dataset_dir: str | None):
    """The dataset's precomputed goal fields (memory-mapped), so no fast marching runs on the env's hot path."""

    return open_field_store(dataset_dir) if dataset_dir else None


def read_protocol(dataset: str | Path, train_splits: list[str], eval_splits: list[str]) -> tuple[dict, dict]:
    """The paper's protocol from a `nav-dataset build` folder: ({split: episodes} to train on, {split: episodes}
    to evaluate). A missing folder or split file is a one-line DatasetError; an empty eval split (built with
    size 0) is left out."""
    root = Path(dataset)
    if not root.is_dir():
        raise DatasetError(f"dataset {root}: no such folder (make one with: nav-dataset build --out {root})")

    def read(split: str) -> list[Episode]:
        path = split_path(root, split)
        if not path.is_file():
            raise DatasetError(f"dataset {root}: split {split!r} is missing ({path} not found; "
                               "is this a nav-dataset build folder?)")
        return read_split(path)

    train = {s: read(s) for s in train_splits}
    if not any(train.values()):
        raise DatasetError(f"dataset {root}: no training episodes in {', '.join(train_splits)}")
    evals = {s: eps for s in eval_splits if (eps := read(s))}
    return train, evals


def quick_start_protocol(cfg: TrainConfig, scenes: SceneLibrary) -> tuple[dict, dict]:
    """Without a dataset: cfg.scenes' own pairs (or cfg.episode_file); seen pairs = the first cfg.eval.pairs
    training pairs per scene, unseen pairs drawn apart from every training pair (0.1 m, as the datasets)."""
    index = PairIndex()
    if cfg.episode_file:
        episodes = read_episodes_file(cfg.episode_file)
        for ep in episodes:
            index.add(ep.scene_id, ep.start_position, ep.goal_position)
    else:
        episodes = sample_episodes(scenes, cfg.scenes, cfg.episodes_per_scene, cfg.seed, cfg.rules, "train", index)
    by_scene: dict[str, list[Episode]] = {}
    for ep in episodes:
        by_scene.setdefault(ep.scene_id, []).append(ep)
    seen = [ep for eps in by_scene.values() for ep in eps[: cfg.eval.pairs]]
    unseen = sample_episodes(scenes, list(by_scene), cfg.eval.pairs, cfg.seed + 1_000_003, cfg.rules, "unseen", index)
    return {"train": episodes}, {"seen_pairs": seen, "unseen_pairs": unseen}


def spread_subset(episodes: list[Episode], n: int) -> list[Episode]:
    """At most n episodes evenly spread over the list (every scene of a split keeps its share); n = 0: all."""
    if n <= 0 or n >= len(episodes):
        return episodes
    return [episodes[i] for i in np.linspace(0, len(episodes) - 1, n).round().astype(int)]


def bc_trajectories(cfg: TrainConfig, train: dict[str, list[Episode]], scenes: SceneLibrary) -> Trajectories:
    """Expert trajectories of every training split, each split cached in its own folder (train and train_aug
    caches stay valid whichever combination a run asks for)."""
    cache = cfg.demo_cache or (str(Path(cfg.dataset) / "demos") if cfg.dataset else None)
    store = _field_store(cfg.dataset)  # the experts read their goals' fields (no fast marching per demo)
    return Trajectories.concat([build_trajectories(eps, scenes, cfg.env, None if cache is None else Path(cache) / split,
                                                   fields=store) for split, eps in train.items()])


def _run(cfg: TrainConfig) -> dict:
    scenes = SceneLibrary(cfg.scene_dir)
    if cfg.dataset:
        train, evals = read_protocol(cfg.dataset, cfg.train_splits, cfg.eval_splits)
    else:
        train, evals = quick_start_protocol(cfg, scenes)
    evals = {name: spread_subset(eps, cfg.eval.max_episodes) for name, eps in evals.items()}
    during = evals.get("seen_pairs")  # periodic evaluation while training (cfg.eval.every_updates)
    store = _field_store(cfg.dataset)
    if cfg.algo == "ppo":
        episodes = [ep for eps in train.values() for ep in eps]
        policy, history = train_ppo(cfg, episodes, scenes, eval_episodes=during, fields=store)
    else:
        policy, history = train_bc(cfg, bc_trajectories(cfg, train, scenes), scenes, eval_episodes=during)
    result = {}
    for name, eps in evals.items():
        result[name] = evaluate(policy, eps, scenes, cfg.env, cfg.eval.deterministic, cfg.eval.seed, cfg.eval.num_envs,
                                fields=store)
        s = result[name]
        print(f"{name:>13}: success {s['success']:.3f}  spl {s['spl']:.3f}  ({s['episodes']} episodes)", flush=True)
    if cfg.log_dir:
        Path(cfg.log_dir).mkdir(parents=True, exist_ok=True)
        # The same checkpoint format as the learner's, so `nav-eval --checkpoint` reads it (weights only:
        # a local run is not resumed).
        last = history[-1] if history else {}
        k = int(last.get("update", last.get("epoch", 0)))
        save_checkpoint(checkpoint_path(cfg.log_dir, k), policy_state=policy.state_dict(),
                        policy_config=to_dict(policy.cfg), env_config=to_dict(cfg.env), algo=cfg.algo, update=k,
                        env_steps=int(last.get("env_steps", 0)), extra={"config": to_dict(cfg)})
        (Path(cfg.log_dir) / "eval.json").write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    sys.exit(cli())
