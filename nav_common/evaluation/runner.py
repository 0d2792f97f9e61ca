"""Episodes of one split over N spawned worker processes, with results that do not depend on N.

The split is cut into fixed chunks of `chunk` consecutive episodes. A chunk is always run the same way - a fresh
batch env of `num_envs` rows refilled from the chunk (nav_common.agent.evaluate.run_episodes), episode i sampling
from its own (seed, i) generator - so its rows are a function of the chunk alone, whichever process runs it and
whatever ran there before. Workers take chunks as they free up; rows are put back in episode order.

Only plain data crosses the process boundary (JSON text of episodes, rows and the actor spec): the checkpoint is
re-read from its file in each worker, with torch.load(weights_only=True).
"""
from __future__ import annotations

import json
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Callable
import torch

from nav_common.errors import EvalError
from nav_common.agent.evaluate import ExpertActor, PolicyActor, run_episodes
from nav_common.agent.checkpoint import load_checkpoint, policy_from_checkpoint
from nav_common.agent.device import resolve
from nav_common.config import from_dict, to_dict
from nav_common.data.fields import open_field_store
from nav_common.sim.env import EnvConfig
from nav_common.sim.scenes import SceneLibrary
from nav_common.data.dataset import episode_from_json, episode_to_json

_W: dict = {}  # per worker process: scenes, env config, actor (set by _init)


@dataclass(frozen=True)
class ActorSpec:
    """What acts: a checkpoint's policy (sampled, or argmax with greedy) or the shortest-path expert."""
    kind: str  # "checkpoint" | "expert"
    checkpoint: str | None = None
    greedy: bool = False
    seed: int = 0
    device: str = "cpu"  # nav-eval --device, where each worker's policy runs

    def to_json(self) -> str:
        return json.dumps(self.__dict__)


def _make_actor(spec: ActorSpec):
    if spec.kind == "expert":
        return ExpertActor()

    policy = policy_from_checkpoint(load_checkpoint(spec.checkpoint)).to(resolve(spec.device))
    return PolicyActor(policy, spec.greedy, spec.seed)


def _init(spec_json: str, env_json: str, scene_dir: str | None, dataset: str | None = None, threads: int = 1) -> None:
    torch.set_num_threads(threads)
    _W.clear()
    try:
        _W.update(scenes=SceneLibrary(scene_dir), env=from_dict(EnvConfig, json.loads(env_json)),
                  actor=_make_actor(ActorSpec(**json.loads(spec_json))),
                  fields=open_field_store(dataset) if dataset else None)  # memory-mapped: shared by workers
    except ValueError as e:  # raising in a Pool initializer would respawn the worker forever: report per chunk
        _W["error"] = f"{type(e).__name__}: {str(e).splitlines()[0]}"


def _run_chunk(task_json: str) -> str:
    """One chunk -> JSON {"chunk", "rows"} or {"chunk", "error"} (errors travel as text: one line for the user)."""

    task = json.loads(task_json)
    if "error" in _W:
        return json.dumps({"chunk": task["chunk"], "error": _W["error"]})
    try:
        eps = [episode_from_json(d, f"episode #{i}") for d, i in zip(task["episodes"], task["indices"])]
        rows = run_episodes(_W["actor"], eps, _W["scenes"], _W["env"], task["num_envs"], task["indices"],
                            set(task["record"]), fields=_W["fields"])
        return json.dumps({"chunk": task["chunk"], "rows": rows})
    except ValueError as e:  # SceneError, EpisodeError, CheckpointError, ...: bad input, not a bug
        return json.dumps({"chunk": task["chunk"], "error": f"{type(e).__name__}: {str(e).splitlines()[0]}"})


def chunk_tasks(episodes, num_envs: int, chunk: int, record: set[int]) -> list[str]:
    tasks = []
    for c, s in enumerate(range(0, len(episodes), chunk)):
        idx = list(range(s, min(s + chunk, len(episodes))))
        tasks.append(json.dumps({"chunk": c, "indices": idx, "num_envs": num_envs, "record": sorted(record & set(idx)),
                                 "episodes": [episode_to_json(episodes[i]) for i in idx]}))
    return tasks


def evaluate_episodes(spec: ActorSpec, episodes, env_cfg, *, scene_dir: str | None = None,
                      dataset: str | None = None, workers: int = 1,
                      num_envs: int = 8, chunk: int = 32, record: set[int] = frozenset(),
                      progress: Callable[[int], None] | None = None) -> list[dict]:
    """Rows (habitat metrics + "index", and "path" for `record`) of every episode, in episode order.
    Raises EvalError (one line) when an episode, scene or checkpoint cannot be used."""

    if not episodes:
        raise EvalError("no episodes to evaluate")
    if chunk < 1 or num_envs < 1 or workers < 1:
        raise EvalError(f"--chunk, --num-envs and --workers must be >= 1 (got {chunk}, {num_envs}, {workers})")
    tasks = chunk_tasks(episodes, num_envs, chunk, set(record))
    init = (spec.to_json(), json.dumps(to_dict(env_cfg)), None if scene_dir is None else str(scene_dir),
            None if dataset is None else str(dataset))
    by_chunk: dict[int, list] = {}

    def take(result_json: str) -> None:
        r = json.loads(result_json)
        if "error" in r:
            raise EvalError(r["error"])
        by_chunk[r["chunk"]] = r["rows"]
        if progress is not None:
            progress(len(r["rows"]))

    workers = min(workers, len(tasks))
    if workers == 1:  # in this process, but through the same JSON hand-over as a worker

        threads = torch.get_num_threads()
        try:
            _init(*init, threads=1)
            for t in tasks:
                take(_run_chunk(t))
        finally:
            torch.set_num_threads(threads)
            _W.clear()
    else:
        # spawn, never fork: a zenoh session (or torch's thread pool) in the parent must not be copied.
        env = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        saved = {k: os.environ.get(k) for k in env}
        os.environ.update(env)  # read by the children's torch at import
        try:
            # ProcessPoolExecutor, not Pool: a worker that dies raises BrokenProcessPool instead of a silent wait.
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init,
                                     initargs=init) as pool:
                futures = [pool.submit(_run_chunk, t) for t in tasks]
                try:
                    for f in as_completed(futures):
                        take(f.result())
                except BaseException:
                    for f in futures:
                        f.cancel()  # an error or ^C: drop the chunks not started yet
                    raise
        except BrokenProcessPool:
            raise EvalError("an evaluation worker process died (out of memory?); try fewer --workers") from None
        finally:
            for k, v in saved.items():
                os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
    return [row for c in range(len(tasks)) for row in by_chunk[c]]
