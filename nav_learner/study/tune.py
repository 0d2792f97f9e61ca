"""nav-study --tune: the same small learning-rate x epochs sweep for PPO and for BC, scored on a dev split no
verdict reads (nav_learner.study.plan.dev_view), the choice saved as DIR/tune.json and applied to every later
`nav-study --out DIR` under the flags given (a flag still wins).

Grid: lr in {f x ppo_lr} / {f x bc_lr} for f in tune_lr_factors; PPO epochs in tune_ppo_epochs (PPO env steps
tune_fraction x ppo_steps, no extension), BC epochs in tune_bc_epochs. One seed (the study's first). Score: the
last-k mean of dev SR, then SPL, then closeness to the preset (ties keep its values). Runs go to
DIR/tune/runs/<algo>-lr<lr>-ep<epochs>/seed<k> and resume.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from nav_learner.study import convergence
from nav_learner.study.arms import ARMS
from nav_learner.study.config import StudyConfig
from nav_learner.study.runner import run_dir

TUNE_FILE = "tune.json"
DEV_SPLIT = ("unseen_pairs",)
TUNED_KEYS = {"ppo": ("ppo_lr", "ppo_epochs"), "bc": ("bc_lr", "bc_epochs")}


def grid(cfg: StudyConfig) -> list[tuple[str, dict]]:
    out = []
    for f in cfg.tune_lr_factors:
        out += [("ppo", {"ppo_lr": float(f"{cfg.ppo_lr * f:.3g}"), "ppo_epochs": e}) for e in cfg.tune_ppo_epochs]
        out += [("bc", {"bc_lr": float(f"{cfg.bc_lr * f:.3g}"), "bc_epochs": e}) for e in cfg.tune_bc_epochs]
    return out


def point_name(algo: str, values: dict) -> str:
    lr, ep = values[f"{algo}_lr"], values[f"{algo}_epochs"]
    return f"{algo}-lr{lr:g}-ep{ep}"


def score(run: Path, k: int) -> dict:
    c = convergence.curve(run, DEV_SPLIT)[-k:]
    sr = [p["success"][DEV_SPLIT[0]] for p in c]
    spl = [p["spl"][DEV_SPLIT[0]] for p in c]
    return {"dev_sr": sum(sr) / len(sr) if sr else 0.0, "dev_spl": sum(spl) / len(spl) if spl else 0.0,
            "evals": len(sr)}


def run_tune(cfg: StudyConfig, view: Path, run_arm, tick_for=lambda name, arm, tcfg, run: None) -> dict:
    """Train every grid point (run_arm: nav_learner.study.runner.run_arm), pick the best per algorithm, write
    DIR/tune.json; returns its content."""

    out, seed, rows = Path(cfg.out), cfg.seeds[0], []
    tdir = out / "tune"
    for algo, values in grid(cfg):
        name = point_name(algo, values)
        extra = {"ppo_steps": max(1, round(cfg.ppo_steps * cfg.tune_fraction))} if algo == "ppo" else {}
        tcfg = dataclasses.replace(cfg, out=str(tdir), cap_factor=1.0, greedy_eval=False, extra_eval_seeds=0,
                                   **values, **extra)
        arm = dataclasses.replace(ARMS[algo], name=name)
        rec = run_arm(arm, tcfg, seed, view, tick_for(name, arm, tcfg, run_dir(tcfg, name, seed)), DEV_SPLIT)
        rows.append({"algo": algo, "name": name, **values, **score(run_dir(tcfg, name, seed), cfg.plateau_k),
                     "wall_s": rec["wall_s"], "reached": rec.get("reached")})
    chosen = {}
    for algo in ("ppo", "bc"):
        base = {"ppo_lr": cfg.ppo_lr, "bc_lr": cfg.bc_lr, "ppo_epochs": cfg.ppo_epochs, "bc_epochs": cfg.bc_epochs}
        # ties (a dev split of a few dozen pairs has them) keep the preset's value
        best = max((r for r in rows if r["algo"] == algo), key=lambda r: (r["dev_sr"], r["dev_spl"], sum(
            r[k] == base[k] for k in TUNED_KEYS[algo])))
        chosen[algo] = {k: best[k] for k in TUNED_KEYS[algo]}
    body = {"chosen": chosen, "grid": rows, "seed": seed, "dev": f"{cfg.dev_pairs} train_aug pairs per training "
            "scene (no verdict reads train_aug)", "score": f"last-{cfg.plateau_k} mean dev SR, then SPL"}
    (out / TUNE_FILE).write_text(json.dumps(body, indent=2) + "\n")
    return body


def tuned_values(out: Path) -> dict:
    """{StudyConfig field: value} chosen by an earlier --tune in DIR (empty if none)."""
    try:
        body = json.loads((Path(out) / TUNE_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return {k: v for algo in body.get("chosen", {}).values() for k, v in algo.items()}
