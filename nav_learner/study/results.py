"""results.json: every arm x split x metric (last-k mean over checkpoints, hierarchical 95 % CIs), the paired
comparisons the claims test, the verdicts, each arm's plateau evidence and budgets, the diagnostics (greedy SR/SPL,
other eval seeds, final entropy), the mechanism analyses, the deviations from the paper and n per cell.
The per-episode rows go to results.json.gz beside it (the same dict plus `rows`)."""
from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from nav_common.files import read_jsonl
from nav_learner.study import convergence, mechanism, stats
from nav_learner.study.arms import ARMS, matched_point, scale
from nav_learner.study.config import StudyConfig
from nav_learner.study.data import EVAL_SPLITS, episode_keys
from nav_learner.study.verdicts import all_verdicts, compute_diffs
from nav_common.data.shift import dataset_shift, shift_lines

# The paper's own numbers. Its figures are images the LaTeX source does not carry, so only what the text states:
# BC ~96 % SR and SPL on seen pairs, 13 points above PPO in SPL; PPO 96.75 % SR on unseen pairs; augmented BC
# "nearly 100 %" on seen pairs. None = only in the (absent) figure.
PAPER = {
    "ppo": {"seen_pairs": {"success": None, "spl": 0.83}, "unseen_pairs": {"success": 0.9675, "spl": None}},
    "bc": {"seen_pairs": {"success": 0.96, "spl": 0.96}},
    "bc_aug": {"seen_pairs": {"success": 1.0, "spl": 1.0}},
}
SCHEMA = 2


def deviations(cfg: StudyConfig) -> list[str]:
    """The preset's deviations from the paper's setup, one line each (the report lists them)."""
    paper = {"num_train_scenes": 4, "num_val_scenes": 14, "train": 2000, "seen_pairs": 200, "unseen_pairs": 200,
             "train_aug": 2000, "unseen_scenes": 994, "max_steps": 500}
    out = [f"{k} = {getattr(cfg, k)} (the paper: {v})" for k, v in paper.items() if getattr(cfg, k) != v]
    fam = (f"training scenes of the {cfg.train_family} family, unseen scenes of the {cfg.val_family} family"
           if cfg.val_family != cfg.train_family else f"all of the {cfg.train_family} family")
    out += [f"scenes and pairs of the dataset {cfg.dataset} instead of Gibson's" if cfg.dataset else
            f"procedural scenes (size {cfg.scene_size}; {fam}) instead of Gibson; geodesic 1-{cfg.max_geodesic:g} m",
            f"depth {cfg.camera}x{cfg.camera}, GRU-{cfg.hidden} (the paper: DD-PPO's ResNet + LSTM, its sensors)",
            "budgets: to a plateau up to a cap (the paper: not stated) - see each arm's budget below",
            "the 1-scene arms are evaluated on their one scene's pairs (the paper does not say)",
            "final numbers are the mean of the last k checkpoints' evaluations (the paper: one final checkpoint)"]
    return out


def load_eval(path: str | Path, keys: list[str]) -> dict[str, dict]:
    body = json.loads(Path(path).read_text())
    return {keys[int(r["index"])]: r for r in body["episodes"]}


def summary(path: str | Path) -> dict:
    agg = json.loads(Path(path).read_text())["aggregate"]
    return {"success": agg["success"], "spl": agg["spl"], "n": agg["episodes"]}


def final_entropy(run: Path) -> float | None:
    """Mean policy entropy over the last 5 logged training rows (PPO logs it; None when absent)."""
    vals = [r["entropy"] for r in read_jsonl(run / "log.jsonl") if r.get("entropy") is not None]
    return float(np.mean(vals[-5:])) if vals else None


def curves(run: Path) -> dict:
    """Learning curves: the learner's training rows and nav-eval's SR / SPL per split per checkpoint."""
    train = [{k: r.get(k) for k in ("update", "epoch", "env_steps", "episode_return", "success", "loss", "entropy",
                                    "cycle_s") if k in r} for r in read_jsonl(run / "log.jsonl")
             if "update" in r or "epoch" in r]
    ev: dict = {}
    for r in read_jsonl(run / "eval.jsonl"):
        if not r.get("greedy"):
            ev.setdefault(r["split"], {})[r["step"]] = {"step": r["step"], "env_steps": r.get("env_steps"),
                                                        "success": r["success"], "spl": r["spl"]}
    return {"train": train, "eval": {s: [v[k] for k in sorted(v)] for s, v in ev.items()}}


def matched_reading(arm: str, seed: int, done: dict, cfg: StudyConfig) -> dict | None:
    """For a scene-ablation arm (Arm.matches): where its experience equals its reference arm's as reached in the
    same seed, and whether its curve got there (then that point's last-k mean is its number and it needs no plateau
    of its own: it stops at a budget by design). None: not such an arm, or its reference has not run."""
    a = ARMS[arm]
    ref = done.get(a.matches, {}).get(seed) if a.matches else None
    point = matched_point(a, cfg, ref.get("reached", {})) if ref else None
    if point is None:
        return None
    run = Path(done[arm][seed]["checkpoint"]).parents[1]
    c = convergence.curve(run, EVAL_SPLITS)
    xs = [convergence.x_of(q, a.algo) for q in c] or [0.0]
    gap = xs[-1] - xs[-2] if len(xs) > 1 else 0.0  # the curve resolves the point to one checkpoint interval
    return {"ref": a.matches, "point": point, "factor": scale(a, cfg), "curve_end": xs[-1],
            "within": xs[-1] >= point - gap / 2}


def arm_rows(cfg: StudyConfig, arm: str, rec: dict, matched: dict | None = None) -> tuple[dict, list[int]]:
    run, view = Path(rec["checkpoint"]).parents[1], Path(rec["view"])
    upto = matched["point"] if matched and matched["within"] else None
    rows, steps = convergence.last_k_rows(run, EVAL_SPLITS, cfg.plateau_k, lambda s: episode_keys(view, s), upto,
                                          ARMS[arm].algo)
    if not all(rows.get(s) for s in EVAL_SPLITS):  # no curve (an old run): the final evaluation alone
        rows = {s: load_eval(rec["eval"][s], episode_keys(view, s)) for s in EVAL_SPLITS}
        steps = []
    return rows, steps


def expert_gap(expert: dict[int, dict[str, str]]) -> dict:
    """The expert's SR - SPL per split, averaged over the seeds' datasets. expert: {seed: {split: result file}}."""
    out = {}
    for split in EVAL_SPLITS:
        g = [summary(f[split])["success"] - summary(f[split])["spl"] for f in expert.values() if split in f]
        if g:
            out[split] = float(np.mean(g))
    return out


def distribution_shift(cfg: StudyConfig, views: dict, arms: dict | None = None) -> dict | None:
    """How far the evaluation splits are from the training pairs (nav_common.data.shift: geodesic, tortuosity,
    expert-path and start-depth distributions, free space; W1 / KS against train), measured on the first seed's
    view that holds every training scene, cached beside it (shift.json: --report-only reuses it), plus BC's drop
    from seen pairs to unseen scenes (the paper's premise: BC degrades there). None when no view is on disk."""

    cands = [v for arm in ("bc", "ppo", *sorted(views)) for _, v in sorted(views.get(arm, {}).items())]
    view = next((v for v in cands if (Path(v) / "unseen_scenes").exists()), None)
    if view is None:
        return None
    cache = Path(view) / "shift.json"
    if cache.is_file():
        rep = json.loads(cache.read_text())
    else:
        rep = dataset_shift(view, max_episodes=min(200, max(cfg.unseen_scenes, 20)), seed=0)
        cache.write_text(json.dumps(rep))
    lines = [f"measured on {Path(view).name} (up to {rep.get('max_episodes')} episodes a split):", "",
             *[f"- {x}" for x in shift_lines(rep)]]
    bc = (arms or {}).get("bc", {}).get("pooled", {})
    if bc.get("seen_pairs") and bc.get("unseen_scenes"):
        m = lambda s: bc[s]["success"].get("mean", float("nan"))  # noqa: E731
        lines += ["", f"- BC's SR drop from seen pairs to unseen scenes: {m('seen_pairs') - m('unseen_scenes'):+.3f} "
                  f"({m('seen_pairs'):.3f} -> {m('unseen_scenes'):.3f}); the paper's premise is a large drop"]
    return {"summary": rep, "lines": lines}


def build_results(cfg: StudyConfig, done: dict[str, dict[int, dict]], expert: dict | None = None) -> dict:
    """done: {arm: {seed: done.json record}} of the finished runs; expert: {seed: {split: expert result file}}."""
    rows, arms = {}, {}
    for arm, seeds in done.items():
        rows[arm], used = {}, {}
        matched = {seed: matched_reading(arm, seed, done, cfg) for seed in seeds}
        for seed, rec in seeds.items():
            rows[arm][seed], used[seed] = arm_rows(cfg, arm, rec, matched[seed])
        ok = {seed: bool(rec.get("converged", False) or (matched[seed] or {}).get("within")) for seed, rec in
              seeds.items()}
        pooled = {s: {m: stats.pooled_summary({seed: {k: r[m] for k, r in rows[arm][seed][s].items()}
                                               for seed in seeds}, m, s == "unseen_scenes", 0, cfg.bootstrap)
                      for m in ("success", "spl")} for s in EVAL_SPLITS}
        runs = {seed: Path(rec["checkpoint"]).parents[1] for seed, rec in seeds.items()}
        diag = {str(seed): {name: {s: summary(p) for s, p in files.items()} for name, files in
                            rec.get("diag", {}).items()} for seed, rec in seeds.items()}
        for seed, rec in seeds.items():
            diag[str(seed)]["final_checkpoint"] = {s: summary(rec["eval"][s]) for s in EVAL_SPLITS}
            diag[str(seed)]["entropy"] = final_entropy(runs[seed])
        arms[arm] = {"label": ARMS[arm].label, "algo": ARMS[arm].algo, "what": ARMS[arm].what, "pooled": pooled,
                     "converged": all(ok.values()),  # (a matched arm read at its reference's point counts)
                     "convergence": {"reason": "; ".join(f"seed {s}: {rec.get('convergence', {}).get('reason', '?')}"
                                                         for s, rec in seeds.items() if not ok[s])},
                     "per_seed": {str(s): {"convergence": {k: v for k, v in rec.get("convergence", {}).items()},
                                           "last_k_steps": used[s], "wall_s": rec["wall_s"],
                                           "reached": rec.get("reached", {}), "budget": rec.get("budget"),
                                           "cap": rec.get("cap"), "budget_unit": rec.get("budget_unit"),
                                           "wall_capped": rec.get("wall_capped", False),
                                           "checkpoint": rec["checkpoint"], "matched": matched[s]}
                                  for s, rec in seeds.items()},
                     "diagnostics": diag, "curves": {str(s): curves(r) for s, r in runs.items()},
                     "paper": PAPER.get(arm, {})}
    diffs = compute_diffs(rows, 0, cfg.bootstrap)
    views = {arm: {seed: Path(rec["view"]) for seed, rec in seeds.items()} for arm, seeds in done.items()}
    results = {"schema": SCHEMA, "seeds": sorted({s for x in done.values() for s in x}), "arms": arms, "diffs": diffs,
               "expert_gap": expert_gap(expert or {}),
               "settings": {k: getattr(cfg, k) for k in ("margin", "gap_scale", "gap_floor", "bootstrap", "plateau_k",
                                                          "plateau_delta", "cap_factor", "vary_data_seed")},
               "deviations": deviations(cfg), "ci_method": stats.__doc__.strip(),
               "mechanism": mechanism.analyses(rows, views, done),
               "distribution_shift": distribution_shift(cfg, views, arms)}
    results["verdicts"] = all_verdicts(results, cfg.margin, 0.05, cfg.gap_scale, cfg.gap_floor)
    results["rows"] = {arm: {str(s): r for s, r in x.items()} for arm, x in rows.items()}
    return results


def write_results(results: dict, out: Path) -> tuple[Path, Path]:
    """DIR/results.json (no per-episode rows, no bootstrap quantiles) and DIR/results.json.gz (everything)."""
    gz = out / "results.json.gz"
    with gzip.open(gz, "wt") as f:
        json.dump(results, f)
    slim = {k: v for k, v in results.items() if k != "rows"}
    slim["diffs"] = {k: {a: b for a, b in d.items() if a != "q"} for k, d in results["diffs"].items()}
    p = out / "results.json"
    p.write_text(json.dumps(slim, indent=1) + "\n")
    return p, gz
