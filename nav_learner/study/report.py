"""report.md and the figures from results.json: the paper's three figures' tables next to its own numbers (and n),
the verdicts with every part's numbers and tests, each arm's plateau evidence and budgets, the diagnostics and
the mechanism analyses, bar charts laid out like the paper's figures (one panel per split, SR and SPL per arm,
95 % CI error bars) and learning curves per arm (training return / BC loss, eval SR per split)."""
from __future__ import annotations

import math
from pathlib import Path

from nav_learner.study import inference
from nav_learner.study.claims import REPORTED
from nav_learner.study.data import EVAL_SPLITS

FIGURES = {  # the paper's figures (and one for its two proposals and hindsight BC): name -> (caption, arms)
    "compr": ("PPO vs BC on the training and zero-shot tasks", ("bc", "ppo")),
    "aug_bc": ("BC, augmented BC and PPO", ("bc", "bc_aug", "ppo")),
    "ablate_scenes": ("PPO and BC on 1 vs 4 training scenes (PPO: same env steps; BC: same epochs)",
                      ("bc_1scene", "bc", "ppo_1scene", "ppo")),
    "ablate_budget": ("1 vs 4 scenes at the other budgets (PPO: 1/N env steps; BC: N x epochs)",
                      ("bc_1scene_tot", "bc", "ppo_1scene_ps", "ppo")),
    "proposals": ("the paper's proposals (max-entropy PPO, BC on noisy demos) and hindsight-relabelled BC",
                  ("ppo", "ppo_maxent", "bc", "bc_noisy", "bc_hindsight")),
    "ablations": ("PPO ablations: GAE lambda 1 (Monte-Carlo), goal in the start frame, no distance-change reward",
                  ("ppo", "ppo_mc", "ppo_absgoal", "ppo_nodist")),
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
    head = "| arm | n (seeds x episodes) | " + " | ".join(f"{SPLIT_NAMES[s]} {METRIC_NAMES[m]} (paper)"
                                                       for s in EVAL_SPLITS for m in METRIC_NAMES) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(EVAL_SPLITS))]
    for a in arms:
        r = results["arms"].get(a)
        if r is None:
            lines.append(f"| {a} (not run) | - |" + " - |" * (2 * len(EVAL_SPLITS)))
            continue
        n = " / ".join(f"{r['pooled'][s]['success'].get('seeds', 0)}x{r['pooled'][s]['success'].get('n', 0)}"
                       for s in EVAL_SPLITS)
        cells = [f"{_fmt(r['pooled'][s][m])} ({_paper(r, s, m)})" for s in EVAL_SPLITS for m in METRIC_NAMES]
        lines.append(f"| {r['label']} | {n} | " + " | ".join(cells) + " |")
    return lines


def _ci(c) -> str:
    return "-" if c is None else f"[{c[0]:+.3f}, {c[1]:+.3f}]"


def verdict_lines(results: dict) -> list[str]:
    out = []
    for v in results["verdicts"]:
        why = ""
        if v["missing"]:
            why = f" (arms not run: {', '.join(v['missing'])})"
        elif v["unconverged"]:
            why = " (" + "; ".join(f"{a}: {r}" for a, r in v["unconverged"].items()) + ")"
        if v.get("as_if"):
            why += f"; the parts alone would say: {v['as_if']}"
        out.append(f"**({v['id']}) {v['claim']}: {v['verdict']}**{why}")
        for p in v["parts"]:
            tag = "primary" if p["primary"] else "secondary" if p.get("decides", True) else "reported only"
            if p.get("diff") is None:
                out.append(f"  - [{tag}] {p['part']}: no data")
                continue
            out.append(f"  - [{tag}] {p['part']}: {p['diff']:+.3f} {_ci(p['ci'])} (seed-t {_ci(p.get('ci_seed_t'))}; "
                       f"{p['seeds']} seeds, {p['n']} episodes, {p.get('scenes')} scenes; {p['margin_why']}; "
                       f"fail-side p {p['p_fail']:.3f}, Holm {p['p_fail_holm']:.3f}) -> **{p['result']}**")
        out.append("")
    return out


def stricter_check(c: dict) -> str:
    """How firm a plateau is, from the curve the test saw: its slope test over 2 evaluations more, and the last-k
    mean's gain over the k before it (a slope test over few noisy points passes slow rises; these show them)."""
    curve, k = c.get("curve") or [], c.get("k")
    w = (c.get("window") or k or 0) + 2
    if not k or len(curve) < w:
        return "-"
    x, y = [p[0] for p in curve], [p[1] for p in curve]
    wider = inference.plateau(x, y, k, c.get("delta", 0.03), window=w)
    out = f"last {w}: {'plateau' if wider['converged'] else wider['reason'].split(' (')[0]}"
    prev = y[-2 * k:-k]
    return out + (f"; gain on the previous {len(prev)}: {sum(y[-k:]) / k - sum(prev) / len(prev):+.3f}" if prev else "")


def convergence_lines(results: dict) -> list[str]:
    lines = ["| arm | seed | converged | plateau evidence (slope over the last w evals) | stricter reading | budget reached / cap | "
             "env steps | gradient steps | wall (min) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in results["arms"].values():
        for seed, ps in r.get("per_seed", {}).items():
            c = ps.get("convergence", {})
            ev = c.get("reason", "?")
            if c.get("slope_ci"):
                ev += (f": slope {c['slope']:+.3f} {_ci(c['slope_ci'])} over the last {c.get('window', c['k'])} evals, "
                       f"last-{c['k']} mean "
                       f"{c['last_k_mean']:.3f} vs best {c['best_k_mean']:.3f} (delta {c['delta']})")
            rc, mt = ps.get("reached", {}), ps.get("matched") or {}
            conv = "yes" if c.get("converged") else "matched" if mt.get("within") else "NO"
            if mt:
                ev += (f"; read at {mt['ref']}'s reached experience x {mt['factor']:g} = {mt['point']:,.0f}"
                       if mt["within"] else f"; its curve ends at {mt['curve_end']:,.0f}, before {mt['ref']}'s "
                       f"reached experience x {mt['factor']:g} = {mt['point']:,.0f}: read at its end")
            lines.append(f"| {r['label']} | {seed} | {conv} | {ev} | "
                         f"{stricter_check(c)} | "
                         f"{ps.get('budget')} / {ps.get('cap')} {ps.get('budget_unit') or ''}"
                         f"{' (wall-time cap)' if ps.get('wall_capped') else ''} | {rc.get('env_steps', '-')} | "
                         f"{rc.get('gradient_steps', '-')} | {ps.get('wall_s', 0) / 60:.1f} |")
    return lines


def diagnostic_lines(results: dict) -> list[str]:
    lines = ["SR / SPL per split (seen, unseen pairs, unseen scenes) of each seed's final checkpoint: sampled with "
             "the protocol's seed, sampled with other seeds, greedy; and the final training-policy entropy.", "",
             "| arm | seed | evaluation | seen | unseen pairs | unseen scenes | entropy |", "|---|---|---|---|---|---|---|"]
    for r in results["arms"].values():
        for seed, d in r.get("diagnostics", {}).items():
            ent = d.get("entropy")
            for name, by in d.items():
                if name == "entropy":
                    continue
                cells = " | ".join(f"{by[s]['success']:.3f} / {by[s]['spl']:.3f}" if s in by else "-"
                                   for s in EVAL_SPLITS)
                lines.append(f"| {r['label']} | {seed} | {name} | {cells} | {'-' if ent is None else f'{ent:.3f}'} |")
    return lines


def mechanism_lines(results: dict) -> list[str]:
    m = results.get("mechanism", {})
    lines = ["Per episode, which arm succeeded (final checkpoints, summed over seeds); McNemar's exact test on the "
             "discordant episodes (summed; per-seed p beside).", "", "| pair @ split | both | only A | only B | "
             "neither | McNemar p (summed) | per seed |", "|---|---|---|---|---|---|---|"]
    for key, c in m.get("contingency", {}).items():
        t = list(c["total"].values())
        per = ", ".join(f"{s}: {v['mcnemar_p']:.3g}" for s, v in c["per_seed"].items())
        lines.append(f"| {key} | {t[0]} | {t[1]} | {t[2]} | {t[3]} | {c['mcnemar_p_summed']:.3g} | {per} |")
    d = m.get("distance")
    if d and "arms" in d:
        e = d["edges_m"]
        lines += ["", "Unseen-pair SR by distance to the nearest training pair (|s0 - s0'| + |g - g'|, m; terciles "
                  + ", ".join(f"{e[i]:.2f}-{e[i + 1]:.2f}" for i in range(len(e) - 1)) + "):", ""]
        for arm, b in d["arms"].items():
            lines.append(f"- {arm}: " + ", ".join("-" if x["sr"] is None else f"{x['sr']:.3f} (n {x['n']})" for x in b))
    elif d:
        lines += ["", f"distance analysis: {d.get('error')}"]
    return lines + coverage_lines(m.get("coverage"))


def coverage_lines(c: dict | None) -> list[str]:
    """The coverage table (nav_learner.study.coverage; docs/study.md says how to read it)."""
    if not c:
        return ["", "coverage: not measured (no arm with recorded paths: StudyConfig.record_paths)"]
    if "arms" not in c:
        return ["", f"coverage: {c.get('error')}"]
    p = c["params"]
    lines = ["", f"Coverage of the successful {p['split']} paths (final checkpoint) by fragments of one library "
             f"trajectory each (within {p['radius_m']:g} m point for point, {p['direction']}, >= {p['min_points']} "
             "points); means per path, n = paths (pooled seeds):", "",
             "| arm | library | n | coverage | fragments / path | longest (points) | library (episodes / points) |",
             "|---|---|---|---|---|---|---|"]
    for arm, a in c["arms"].items():
        sizes = [s["library_size"] for s in a["per_seed"].values() if "library_size" in s]
        for lib, v in a["pooled"].items():
            size = " + ".join(f"{s[lib]['episodes']} / {s[lib]['points']}" for s in sizes if isinstance(s.get(lib), dict))
            if any(s.get("subsampled") for s in sizes) and lib == "own_rollouts":
                size += " (subsampled)"
            cells = " | ".join(f"{v[k]:.3f}" if k == "coverage" else f"{v[k]:.2f}" for k in ("coverage", "fragments",
                                                                                             "longest")) \
                if v["n"] else "- | - | -"
            lines.append(f"| {arm} | {lib} | {v['n']} | {cells} | {size or '-'} |")
        notes = [f"seed {s}: {v['note']}" for s, v in a["per_seed"].items() if "note" in v]
        if notes:
            lines.append(f"| {arm} | - | 0 | {'; '.join(notes)} | | | |")
    return lines


def write_report(results: dict, out: Path, title: str) -> Path:
    s = results["settings"]
    lines = [f"# {title}", "", f"Seeds: {', '.join(map(str, results['seeds']))}. Actions sampled at evaluation "
             f"(the paper's protocol). Cells: last-{s['plateau_k']} mean [hierarchical 95 % CI] (seed -> scene on "
             "unseen scenes -> episode); (paper) is the paper's number where its text states one, `fig.` where it "
             "is only in a figure the source does not carry. n: seeds x episodes per split.", "",
             ("Seed k is training seed k and data seed data_seed + k for every arm alike (the pairs resampled, the "
              "scene set fixed): the algorithm claims (1-4) vary both, the scene claim (5) keeps its scenes."
              if s.get("vary_data_seed") else "Seed k is training seed k; the pairs (data seed) are fixed."), "",
             "Deviations from the paper:", "", *[f"- {d}" for d in results.get("deviations", [])], ""]
    for name, (caption, arms) in FIGURES.items():
        lines += [f"## {name}: {caption}", "", *table(results, arms), "", f"![{name}](figures/{name}.png)", ""]
    lines += ["## Verdicts", "", f"margin m = {s['margin']}; claim 4's margin = max({s['gap_scale']} x the expert's "
              f"SR - SPL gap on the split, {s['gap_floor']}); expert gaps: "
              + (", ".join(f"{k} {v:.3f}" for k, v in results.get("expert_gap", {}).items()) or "not measured")
              + ". Tests (nav_learner/study/inference.py): 'A > B' holds when the CI's lower end is > 0 and the "
              "difference > m, is 'inside band' (counts as failing) when the CI lies in [-m, m], fails when the "
              "CI's upper end is < 0; '~' holds inside [-m, m] and fails outside it. The fail side is Holm-"
              "corrected within each claim; a claim holds when its primary parts all hold and nothing fails ('reported "
              "only': a quantity the paper does not state, never deciding). One "
              "seed: 'inconclusive (one seed)'; an arm that hit its cap unconverged: 'inconclusive (not converged)'.",
              "", *verdict_lines(results)]
    lines += ["## Reported, not judged: the paper's proposals, hindsight BC and the ablations", "",
              "The paper: an absolute goal costs PPO 40 % of its SR (one room); without the distance-change reward "
              "PPO fails completely. Differences to the base arm (last-k means, hierarchical 95 % CI):", ""]
    for key, d in results["diffs"].items():
        if any(key.split(":")[1].startswith(f"{n}-") for n, _ in REPORTED):
            lines.append(f"- {key}: {d['mean']:+.3f} {_ci(d['ci'])}")
    lines += ["", "## Convergence and budgets", "", *convergence_lines(results), "",
              "## Diagnostics", "", *diagnostic_lines(results), "",
              "## Mechanism", "", *mechanism_lines(results), "",
              "## Distribution shift of the unseen scenes", "",  # results.distribution_shift
              *((results.get("distribution_shift") or {}).get("lines")
                or ["not measured (no view of this study is on disk)"]), ""]
    lines += ["## Learning curves", ""] + [f"![{a}](figures/curves-{a}.png)" for a in results["arms"]]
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
