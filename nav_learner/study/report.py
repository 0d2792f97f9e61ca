"""report.md and the figures from results.json: the paper's three figures' tables next to its own numbers, one
verdict line per claim, bar charts laid out like the paper's figures (one panel per split, SR and SPL per arm,
95 % CI error bars) and learning curves per arm (training return / BC loss, eval SR per split)."""
from __future__ import annotations

import math
from pathlib import Path

from nav_learner.study.data import EVAL_SPLITS

FIGURES = {  # the paper's figures (and one for its two proposals): name -> (caption, arms)
    "compr": ("PPO vs BC on the training and zero-shot tasks", ("bc", "ppo")),
    "aug_bc": ("BC, augmented BC and PPO", ("bc", "bc_aug", "ppo")),
    "ablate_scenes": ("PPO and BC on 1 vs 4 training scenes", ("bc_1scene", "bc", "ppo_1scene", "ppo")),
    "proposals": ("the paper's proposals: stronger max-entropy PPO, BC on noisy demos", ("ppo", "ppo_maxent", "bc",
                                                                                          "bc_noisy")),
}
SPLIT_NAMES = {"seen_pairs": "seen (s0, g)", "unseen_pairs": "unseen (s0, g)", "unseen_scenes": "unseen scenes"}
METRIC_NAMES = {"success": "SR", "spl": "SPL"}


def _fmt(m: dict | None) -> str:
    if not m or m.get("mean") is None or (isinstance(m["mean"], float) and math.isnan(m["mean"])):
        return "-"
    return f"{m['mean']:.3f} [{m['ci'][0]:.2f}, {m['ci'][1]:.2f}]"


def _paper(arm: dict, split: str, metric: str) -> str:
    v = arm.get("paper", {}).get(split, {}).get(metric)
    return f"{v:.3f}" if v is not None else "fig."


def table(results: dict, arms: tuple[str, ...]) -> list[str]:
    head = "| arm | " + " | ".join(f"{SPLIT_NAMES[s]} {METRIC_NAMES[m]} (paper)" for s in EVAL_SPLITS
                                   for m in METRIC_NAMES) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(EVAL_SPLITS))]
    for a in arms:
        r = results["arms"].get(a)
        if r is None:
            lines.append(f"| {a} (not run) |" + " - |" * (2 * len(EVAL_SPLITS)))
            continue
        cells = [f"{_fmt(r['pooled'][s][m])} ({_paper(r, s, m)})" for s in EVAL_SPLITS for m in METRIC_NAMES]
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    return lines


def verdict_lines(results: dict) -> list[str]:
    out = []
    for v in results["verdicts"]:
        why = ""
        if v["missing"]:
            why = f" (arms not run: {', '.join(v['missing'])})"
        elif v["under_trained"]:
            why = " (seen-pairs SR below the bar: " + ", ".join(f"{a} {s:.2f}" for a, s in
                                                                v["under_trained"].items()) + ")"
        out.append(f"**({v['id']}) {v['claim']}: {v['verdict']}**{why}")
        for p in v["parts"]:
            num = (f"{p['diff']:+.3f} [{p['ci'][0]:+.3f}, {p['ci'][1]:+.3f}]" if p.get("diff") is not None
                   else "no data")
            out.append(f"  - {p['part']}: {num} -> {p['result']}")
        out.append("")
    return out


def write_report(results: dict, out: Path, title: str) -> Path:
    s = results["settings"]
    lines = [f"# {title}", "", f"Seeds: {', '.join(map(str, results['seeds']))}. Actions sampled at evaluation "
             f"(the paper's protocol). Cells: pooled mean [95 % CI]; (paper) is the paper's number where its text "
             "states one, `fig.` where it is only in a figure the source does not carry.", ""]
    for name, (caption, arms) in FIGURES.items():
        lines += [f"## {name}: {caption}", "", *table(results, arms), "", f"![{name}](figures/{name}.png)", ""]
    lines += ["## Verdicts", "", f"Tests on the 95 % CI of paired per-episode differences; margin m = {s['margin']}; "
              f"an arm with seen-pairs SR < {s['converged_sr']} is under-trained. 'beats': lo > 0 holds, hi < 0 or "
              "CI inside [-m, m] fails; 'close' (~): CI inside [-m, m] holds, outside fails; 'nearly matched by': "
              "hi <= m holds, lo > m fails; otherwise inconclusive.", "", *verdict_lines(results)]
    lines += ["## The paper's proposals (not among its claims: reported, not judged)", ""]
    for new, base in (("ppo_maxent", "ppo"), ("bc_noisy", "bc")):
        for split in ("unseen_pairs", "unseen_scenes"):
            for m in METRIC_NAMES:
                d = results["diffs"].get(f"{m}:{new}-{base}@{split}")
                if d is not None:
                    lines.append(f"- {METRIC_NAMES[m]} {new} - {base} on {split}: {d['mean']:+.3f} "
                                 f"[{d['ci'][0]:+.3f}, {d['ci'][1]:+.3f}]")
    lines += ["", "## Timing", "", "| arm | seed | wall (min) | PPO train wall to SR >= 0.9 on unseen pairs (min) | env steps "
              "then | mean update cycle (s): gather / update / worker collect |", "|---|---|---|---|---|---|"]
    for a, r in results["arms"].items():
        for seed, w in r["wall_s"].items():
            t = r["timing"].get(seed, {})
            hit = t.get("wall_s_to_sr_0.9")
            split = (f"{t['mean_cycle_s']:.2f}: {t['mean_gather_s']:.2f} / {t['mean_update_s']:.2f} / "
                     f"{t['mean_collect_s']:.2f}" if t.get("mean_cycle_s") else "-")
            lines.append(f"| {r['label']} | {seed} | {w / 60:.1f} | {'-' if hit is None else f'{hit / 60:.1f}'} | "
                         f"{t.get('env_steps_to_sr_0.9', '-')} | {split} |")
    lines += ["", "## Learning curves", ""] + [f"![{a}](figures/curves-{a}.png)" for a in results["arms"]]
    lines += ["", "## How the intervals are made", "", results["ci_method"], ""]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _plt():
    import matplotlib

    matplotlib.use("Agg")  # files only, no display
    import matplotlib.pyplot as plt

    return plt


def bar_figure(results: dict, name: str, path: Path) -> None:
    plt = _plt()
    caption, arms = FIGURES[name]
    arms = [a for a in arms if a in results["arms"]]
    fig, axes = plt.subplots(len(EVAL_SPLITS), 1, figsize=(6.5, 2.6 * len(EVAL_SPLITS)), squeeze=False)
    width = 0.8 / max(len(arms), 1)
    for ax, split in zip(axes[:, 0], EVAL_SPLITS):
        for i, a in enumerate(arms):
            r = results["arms"][a]
            ms = [r["pooled"][split][m] for m in METRIC_NAMES]
            x = [j + (i - (len(arms) - 1) / 2) * width for j in range(len(ms))]
            err = [[max(0.0, m["mean"] - m["ci"][0]) for m in ms], [max(0.0, m["ci"][1] - m["mean"]) for m in ms]]
            ax.bar(x, [m["mean"] for m in ms], width, yerr=err, capsize=3, label=r["label"])
        ax.set_xticks(range(len(METRIC_NAMES)), [METRIC_NAMES[m] for m in METRIC_NAMES])
        ax.set_ylim(0, 1.05)
        ax.set_title(SPLIT_NAMES[split], fontsize=10)
        ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(caption, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def curve_figure(results: dict, arm: str, path: Path) -> None:
    plt = _plt()
    r = results["arms"][arm]
    ppo = r["algo"] == "ppo"
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.2))
    xkey = "env_steps" if ppo else "epoch"
    for seed, c in r["curves"].items():
        tr = [t for t in c["train"] if t.get(xkey) is not None]
        ykey = "episode_return" if ppo else "loss"
        pts = [(t[xkey], t[ykey]) for t in tr if t.get(ykey) is not None]
        if pts:
            left.plot(*zip(*pts), label=f"seed {seed}", lw=1)
        for split in EVAL_SPLITS:
            ev = c["eval"].get(split, [])
            pts = [((e["env_steps"] if ppo else e["step"]), e["success"]) for e in ev]
            if pts:
                right.plot(*zip(*pts), marker=".", label=f"{SPLIT_NAMES[split]} (seed {seed})")
    left.set_xlabel("env steps" if ppo else "epochs")
    left.set_ylabel("training-episode return" if ppo else "BC loss")
    right.set_xlabel("env steps" if ppo else "epochs")
    right.set_ylabel("eval SR (sampled)")
    right.set_ylim(0, 1.05)
    right.legend(fontsize=7)
    fig.suptitle(f"{r['label']}: learning curves", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_figures(results: dict, out: Path) -> list[Path]:
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, (_, arms) in FIGURES.items():
        if any(a in results["arms"] for a in arms):
            paths.append(fig_dir / f"{name}.png")
            bar_figure(results, name, paths[-1])
    for arm in results["arms"]:
        paths.append(fig_dir / f"curves-{arm}.png")
        curve_figure(results, arm, paths[-1])
    return paths
