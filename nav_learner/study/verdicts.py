"""Verdicts: the claims (nav_learner.study.claims) judged on per-episode rows -> holds / fails / inconclusive.

compute_diffs turns per-episode rows into each part's hierarchical-bootstrap distribution (nav_learner.study.stats);
judge reads them. A claim, in this order:
    inconclusive (missing arms)    an arm it needs was not run
    inconclusive (one seed)        fewer than 2 training seeds: seed-to-seed variation is unmeasured
    inconclusive (not converged)   an arm it needs hit its cap without passing the plateau test
    fails                          any part (primary or secondary) fails or lies inside the band, Holm-corrected
                                   over the claim's parts at alpha = 0.05 (a `reported` part, one the paper does
                                   not state, is shown with its own outcome and decides nothing)
    holds                          every primary part holds (and nothing fails)
    inconclusive                   otherwise
The parts and their numbers are always shown, whatever the verdict.
"""
from __future__ import annotations

from nav_learner.study import inference, stats
from nav_learner.study.claims import CLAIMS, Part, arms_of, episode_value, needed_parts, parts_of

HOLDS, FAILS, INCONCLUSIVE, INSIDE_BAND = (inference.HOLDS, inference.FAILS, inference.INCONCLUSIVE,
                                           inference.INSIDE_BAND)
MISSING, ONE_SEED, NOT_CONVERGED = ("inconclusive (missing arms)", "inconclusive (one seed)",
                                    "inconclusive (not converged)")

Rows = dict  # {arm: {seed: {split: {episode key: row}}}}


def _values(rows: Rows, p: Part, split: str) -> dict[int, dict[str, float]]:
    """{seed: {key: per-episode value}}: arm a's, or a - b on the episodes both ran in the same seed."""
    out = {}
    for seed, by_split in rows.get(p.a, {}).items():
        ra = by_split.get(split, {})
        rb = None if p.b is None else rows.get(p.b, {}).get(seed, {}).get(split)
        if p.b is not None and not rb:
            continue
        keys = [k for k in ra if rb is None or k in rb]
        out[seed] = {k: episode_value(p.kind, ra[k]) - (0.0 if rb is None else episode_value(p.kind, rb[k]))
                     for k in keys}
    return out


def diff_of(rows: Rows, p: Part, seed: int = 0, resamples: int = 2000) -> dict | None:
    comps = [(1.0, p.split)] + ([(-1.0, p.minus_split)] if p.minus_split else [])
    groups = [(w, {s: stats.group_by_scene(v) for s, v in _values(rows, p, split).items() if v})
              for w, split in comps]
    if any(not g for _, g in groups):
        return None
    return stats.hier_boot(groups, p.cluster, seed, resamples)


def compute_diffs(rows: Rows, seed: int = 0, resamples: int = 2000, parts: list[Part] | None = None) -> dict:
    out = {}
    for p in parts if parts is not None else needed_parts():
        if p.a in rows and (p.b is None or p.b in rows):
            d = diff_of(rows, p, seed, resamples)
            if d is not None:
                out[p.key] = d
    return out


def part_margin(p: Part, margin: float, expert_gap: dict, gap_scale: float, gap_floor: float) -> tuple[float, str]:
    if p.margin_rule == "expert_gap":
        g = expert_gap.get(p.split)
        if g is None:
            return margin, f"margin {margin:g} (no expert evaluation of {p.split})"
        m = max(gap_scale * g, gap_floor)
        return m, f"margin {m:.3f} = max({gap_scale:g} x the expert's SR-SPL gap {g:.3f}, {gap_floor:g})"
    return margin, f"margin {margin:g}"


def judge(claim: dict, results: dict, margin: float = 0.05, alpha: float = inference.ALPHA, gap_scale: float = 2.0,
          gap_floor: float = 0.02) -> dict:
    arms = results.get("arms", {})
    missing = [a for a in arms_of(claim) if a not in arms]
    unconverged = {a: arms[a].get("convergence", {}).get("reason", "not converged") for a in arms_of(claim)
                   if a in arms and not arms[a].get("converged", True)}
    diffs = results.get("diffs", {})
    primary = {p.key for p in claim["primary"]}
    parts, inputs = [], []
    for p in parts_of(claim):
        d = diffs.get(p.key)
        m, why = part_margin(p, margin, results.get("expert_gap", {}), gap_scale, gap_floor)
        thr = (1.0 - margin) if p.test == "exceeds" and p.threshold is None else p.threshold
        row = {"part": p.text(), "key": p.key, "test": p.test, "primary": p.key in primary, "decides": p.decides,
               "margin": m,
               "margin_why": why, "diff": None if d is None else d["mean"]}
        if thr is not None:
            row["threshold"] = thr
        if d is not None:
            row.update(ci=d["ci"], ci_seed_t=d.get("ci_seed_t"), seeds=d["seeds"], n=d["n"], scenes=d.get("scenes"))
            inputs.append({"test": p.test, "mean": d["mean"], "ci": d["ci"], "q": d["q"], "margin": m,
                           "threshold": thr or 0.0})
        else:
            inputs.append(None)
        parts.append(row)
    outcomes = _outcomes(inputs, [p.decides for p in parts_of(claim)], alpha)
    for row, inp, o in zip(parts, inputs, outcomes):
        row["result"] = o if inp is not None else "no data"
        if inp is not None:
            row["p_fail"], row["p_fail_holm"] = inp["p_fail"], inp["p_fail_holm"]
    seeds = min([r["seeds"] for r in parts if r.get("seeds")] or [0])
    if missing:
        verdict = MISSING
    elif seeds < 2:
        verdict = ONE_SEED
    elif unconverged:
        verdict = NOT_CONVERGED
    elif _broken(parts, outcomes, inputs):
        verdict = FAILS
    elif all(r["result"] == HOLDS for r in parts if r["primary"]):
        verdict = HOLDS
    else:
        verdict = INCONCLUSIVE
    return {"id": claim["id"], "claim": claim["text"], "verdict": verdict, "missing": missing, "seeds": seeds,
            "unconverged": unconverged, "parts": parts,
            "as_if": _as_if(parts, outcomes, inputs) if verdict.startswith("inconclusive (") else None}


def _outcomes(inputs: list, decides: list[bool], alpha: float) -> list[str]:
    """Each part's outcome; Holm runs over the parts that decide the claim, the reported-only ones apart (their own
    family), so a quantity the paper does not state neither breaks the claim nor dilutes its correction."""
    out = [inference.INCONCLUSIVE] * len(inputs)
    for flag in (True, False):
        idx = [i for i, d in enumerate(decides) if d is flag]
        for i, o in zip(idx, inference.judge_parts([inputs[i] for i in idx], alpha)):
            out[i] = o
    return out


def _broken(parts, outcomes, inputs) -> bool:
    """A part that decides the claim fails or lies inside the band (after Holm)."""
    return any(o in (FAILS, INSIDE_BAND) for i, o, r in zip(inputs, outcomes, parts) if i is not None and r["decides"])


def _as_if(parts, outcomes, inputs) -> str:
    """What the parts alone would say (shown beside a gated verdict: the gate, not the numbers, decided it)."""
    if _broken(parts, outcomes, inputs):
        return FAILS
    if all(r["result"] == HOLDS for r in parts if r["primary"]) and any(r["primary"] for r in parts):
        return HOLDS
    return INCONCLUSIVE


def all_verdicts(results: dict, margin: float = 0.05, alpha: float = inference.ALPHA, gap_scale: float = 2.0,
                 gap_floor: float = 0.02) -> list[dict]:
    return [judge(c, results, margin, alpha, gap_scale, gap_floor) for c in CLAIMS]
