"""Has an arm converged, and its final numbers: read from the run folder's per-checkpoint evaluations.

nav-eval (the watcher nav-train starts) evaluates every checkpoint on every split and appends a line per
(checkpoint, split) to eval.jsonl, its per-episode rows in eval/<ckpt>-<split>.json. The plateau test
(nav_learner.study.inference.plateau) runs on the mean sampled SR over the splits at each checkpoint (one curve, less
noisy than three); the arm's final per-episode rows are the average of the last k checkpoints' rows (an episode's
success becomes the share of those k evaluations it succeeded in), so the final number is the last-k mean.
"""
from __future__ import annotations

import json
from pathlib import Path

from nav_common.files import read_jsonl
from nav_learner.study import inference


def curve(run: Path, splits) -> list[dict]:
    """[{step, env_steps, success: {split: SR}, spl: {split: SPL}, result: {split: file}}] for the checkpoints
    evaluated (sampled actions) on every split, in step order."""
    by: dict[int, dict] = {}
    for r in read_jsonl(Path(run) / "eval.jsonl"):
        if r.get("greedy") or r.get("split") not in splits:
            continue
        c = by.setdefault(int(r["step"]), {"step": int(r["step"]), "env_steps": r.get("env_steps"), "success": {},
                                           "spl": {}, "result": {}})
        c["success"][r["split"]], c["spl"][r["split"]], c["result"][r["split"]] = r["success"], r["spl"], r["result"]
    return [by[k] for k in sorted(by) if set(by[k]["success"]) >= set(splits)]


def check(run: Path, splits, algo: str, k: int, delta: float, half: bool = False) -> dict:
    """The plateau test on the run's curve; x = env steps (PPO) or epochs (BC); half: its slope over the second
    half of the curve (inference.plateau)."""
    c = curve(run, splits)
    x = [x_of(p, algo) for p in c]
    y = [sum(p["success"].values()) / len(splits) for p in c]
    out = inference.plateau(x, y, k, delta, half)
    out["last_steps"] = [p["step"] for p in c[-k:]]
    out["curve"] = [[a, round(b, 4)] for a, b in zip(x, y)]
    return out


def x_of(p: dict, algo: str) -> float:
    """A curve point's experience: env steps (PPO), the checkpoint's epoch (BC)."""
    return float(p["env_steps"] if algo == "ppo" and p["env_steps"] is not None else p["step"])


def last_k_rows(run: Path, splits, k: int, keys_of, upto: float | None = None,
                algo: str = "ppo") -> tuple[dict[str, dict[str, dict]], list[int]]:
    """{split: {episode key: row}} averaged over the last k evaluated checkpoints (success and spl become
    means; the last checkpoint's row otherwise), and the steps used. keys_of(split) -> the view's episode keys.
    upto: the last k ending at the checkpoint nearest that experience (x_of) instead of the curve's end."""
    c = curve(run, splits)
    if upto is not None and c:
        end = min(range(len(c)), key=lambda i: (abs(x_of(c[i], algo) - upto), i))
        c = c[:end + 1]
    c = c[-k:]
    out: dict[str, dict[str, dict]] = {}
    for split in splits:
        keys = keys_of(split)
        acc: dict[str, dict] = {}
        for p in c:
            body = json.loads(Path(p["result"][split]).read_text())
            for r in body["episodes"]:
                key = keys[int(r["index"])]
                a = acc.setdefault(key, {**r, "success": 0.0, "spl": 0.0, "evals": 0, "last_success": 0.0})
                a["success"] += float(r["success"])
                a["spl"] += float(r["spl"])
                a["evals"] += 1
                a["last_success"] = float(r["success"])  # the final checkpoint's outcome (McNemar needs 0/1)
        for a in acc.values():
            a["success"] /= a["evals"]
            a["spl"] /= a["evals"]
        out[split] = acc
    return out, [p["step"] for p in c]
