"""results.json: every arm x split x metric per seed and pooled with 95 % CIs, the paired differences the
claims test, the verdicts, the learning curves and the timings (read back from the run folders)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nav_common.evaluation.output import read_jsonl
from nav_learner.study import stats
from nav_learner.study.arms import ARMS
from nav_learner.study.config import StudyConfig
from nav_learner.study.data import EVAL_SPLITS, episode_keys
from nav_learner.study.verdicts import all_verdicts, needed_diffs

# The paper's own numbers. Its figures are images the LaTeX source does not carry, so only what the text states:
# BC ~96 % SR and SPL on seen pairs, 13 points above PPO in SPL; PPO 96.75 % SR on unseen pairs; augmented BC
# "nearly 100 %" on seen pairs. None = only in the (absent) figure.
PAPER = {
    "ppo": {"seen_pairs": {"success": None, "spl": 0.83}, "unseen_pairs": {"success": 0.9675, "spl": None}},
    "bc": {"seen_pairs": {"success": 0.96, "spl": 0.96}},
    "bc_aug": {"seen_pairs": {"success": 1.0, "spl": 1.0}},
}


def load_rows(done: dict) -> dict[str, dict[str, dict]]:
    """{split: {episode key: row}} of one finished run's final evaluation."""
    out = {}
    for split in EVAL_SPLITS:
        body = json.loads(Path(done["eval"][split]).read_text())
        keys = episode_keys(Path(done["view"]), split)
        out[split] = {keys[int(r["index"])]: r for r in body["episodes"]}
    return out


def curves(run: Path) -> dict:
    """Learning curves of one run: the learner's training rows and nav-eval's SR/SPL per split per checkpoint."""
    train = []
    for r in read_jsonl(run / "log.jsonl"):
        if "update" in r or "epoch" in r:
            train.append({k: r.get(k) for k in ("update", "epoch", "env_steps", "episode_return", "success", "spl",
                                                 "sps", "cycle_s", "gather_s", "update_s", "collect_s",
                                                 "chunk_path_s", "loss", "accuracy", "entropy") if k in r})
    ev = {}
    for r in read_jsonl(run / "eval.jsonl"):
        ev.setdefault(r["split"], {})[r["step"]] = {"step": r["step"], "env_steps": r.get("env_steps"),
                                                    "success": r["success"], "success_ci": r.get("success_ci"),
                                                    "spl": r["spl"]}
    return {"train": train, "eval": {s: [v[k] for k in sorted(v)] for s, v in ev.items()}}


def timing(c: dict, split: str = "unseen_pairs", bar: float = 0.9) -> dict:
    """PPO's training wall time (sum of update cycles) to the first checkpoint with SR >= bar on `split`, and
    where an update's time goes (means over the run)."""
    train = [r for r in c["train"] if "cycle_s" in r]
    out: dict = {}
    if train:
        for k in ("cycle_s", "gather_s", "update_s", "collect_s", "chunk_path_s", "sps"):
            vals = [r[k] for r in train if r.get(k) is not None]
            out[f"mean_{k}"] = float(np.mean(vals)) if vals else None
        out["train_wall_s"] = float(sum(r["cycle_s"] for r in train))
    hit = next((r for r in c["eval"].get(split, []) if r["success"] >= bar), None)
    if hit is not None and train:
        out[f"wall_s_to_sr_{bar:g}"] = float(sum(r["cycle_s"] for r in train if r.get("update", 0) <= hit["step"]))
        out[f"env_steps_to_sr_{bar:g}"] = hit["env_steps"]
    return out


def build_results(cfg: StudyConfig, done: dict[str, dict[int, dict]]) -> dict:
    """done: {arm: {seed: done.json record}} of the finished runs."""
    rows = {arm: {seed: load_rows(rec) for seed, rec in seeds.items()} for arm, seeds in done.items()}
    arms = {}
    for arm, seeds in rows.items():
        per_seed = {seed: {s: stats.run_summary(list(r[s].values()), seed, cfg.bootstrap) for s in EVAL_SPLITS}
                    for seed, r in seeds.items()}
        pooled = {s: stats.pooled_summary({seed: list(r[s].values()) for seed, r in seeds.items()}, 0, cfg.bootstrap)
                  for s in EVAL_SPLITS}
        runs = {seed: Path(rec["checkpoint"]).parents[1] for seed, rec in done[arm].items()}
        cur = {seed: curves(run) for seed, run in runs.items()}
        arms[arm] = {"label": ARMS[arm].label, "algo": ARMS[arm].algo, "what": ARMS[arm].what,
                     "seeds": {str(k): v for k, v in per_seed.items()}, "pooled": pooled,
                     "wall_s": {str(k): rec["wall_s"] for k, rec in done[arm].items()},
                     "final_checkpoint": {str(k): rec["checkpoint"] for k, rec in done[arm].items()},
                     "curves": {str(k): v for k, v in cur.items()},
                     "timing": {str(k): timing(v) for k, v in cur.items()} if ARMS[arm].algo == "ppo" else {},
                     "paper": PAPER.get(arm, {})}
    diffs = {}
    for p in needed_diffs():
        if p.a not in rows or (p.b is not None and p.b not in rows):
            continue
        a = {seed: r[p.split] for seed, r in rows[p.a].items()}
        b = None if p.b is None else {seed: r[p.split] for seed, r in rows[p.b].items()}
        d = stats.paired_diff(a, b, p.kind, 0, cfg.bootstrap)
        if d is not None:
            diffs[p.key] = d
    results = {"seeds": list(cfg.seeds), "arms": arms, "diffs": diffs,
               "settings": {"converged_sr": cfg.converged_sr, "margin": cfg.margin, "bootstrap": cfg.bootstrap},
               "ci_method": stats.__doc__.strip()}
    results["verdicts"] = all_verdicts(results, cfg.converged_sr, cfg.margin)
    return results
