"""The learner's own periodic evaluation (a stand-in until the nav-eval service plugs in).

Every `every` updates the learner runs each eval split's episodes exactly once with the current weights and
SAMPLED actions (the paper's protocol; nav_common.agent.evaluate), on held-out pairs read from a dataset
folder in habitat's layout (`<data>/<split>/<split>.json.gz`, as `nav-dataset build` / nav-train write it).
Each result is one row {step, env_steps, update, split, episodes, success, spl, soft_spl} appended to
<out>/eval.jsonl, `step` the update as in nav-eval's rows (one meaning for every writer of eval.jsonl);
the learner also logs it to TensorBoard and publishes it on nav/<run>/metrics/learner.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from nav_common.agent.evaluate import evaluate
from nav_common.data.dataset import read_split
from nav_common.sim.env import EnvConfig
from nav_common.sim.episode import Episode
from nav_common.sim.scenes import SceneLibrary


def load_eval_splits(data: str | Path, splits: list[str], limit: int = 0) -> dict[str, list[Episode]]:
    """{split: episodes} (the first `limit` of each when limit > 0); a missing split is a one-line error."""
    out = {}
    for s in splits:
        try:
            eps = read_split(data, s)
        except FileNotFoundError:
            raise ValueError(f"--service.eval_data {data}: no split {s!r} (expected {data}/{s}/{s}.json.gz; "
                             f"build it with nav-dataset build or fix --service.eval_splits)") from None
        if not eps:
            raise ValueError(f"--service.eval_data {data}: split {s!r} has no episodes")
        out[s] = eps[:limit] if limit > 0 else eps
    return out


class PeriodicEval:
    def __init__(self, splits: dict[str, list[Episode]], env: EnvConfig, scene_dir: str | None, out: Path,
                 num_envs: int = 8, seed: int = 0, deterministic: bool = False):
        self.splits, self.env, self.out = splits, env, Path(out)
        self.scenes = SceneLibrary(scene_dir)
        self.num_envs, self.seed, self.deterministic = num_envs, seed, deterministic

    def run(self, policy, update: int, env_steps: int) -> list[dict]:
        """Evaluate every split once; returns the rows (also appended to eval.jsonl)."""
        rows = []
        for name, eps in self.splits.items():
            t0 = time.perf_counter()
            s = evaluate(policy, eps, self.scenes, self.env, self.deterministic, self.seed, self.num_envs)
            rows.append({"step": update, "env_steps": env_steps, "update": update, "split": name, "episodes": int(s["episodes"]),
                         "success": float(s["success"]), "spl": float(s["spl"]), "soft_spl": float(s["soft_spl"]),
                         "eval_s": time.perf_counter() - t0})
        with open(self.out / "eval.jsonl", "a") as f:
            for r in rows:
                f.write(json.dumps(r) + "\n")
        return rows
