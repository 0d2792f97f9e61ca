"""The paper's five claims as pure functions of a results dict -> holds / fails / inconclusive.

Each claim is a conjunction of parts; a part is a test on the 95 % CI [lo, hi] of one paired difference
(nav_learner.study.stats.paired_diff, results["diffs"][key]) with the equivalence margin m:
    beats      (A > B):   holds if lo > 0;  fails if hi < 0 or the CI lies inside [-m, m] (no difference worth
                          the name);  else inconclusive
    close      (A ~ B):   holds if the CI lies inside [-m, m];  fails if lo > m or hi < -m;  else inconclusive
    not_worse  (B nearly matches A, d = A - B):  holds if hi <= m;  fails if lo > m;  else inconclusive
A claim holds when every part holds, fails when any part fails, else is inconclusive. Before that: a claim
whose arms are missing is `inconclusive (missing arms)`, and one resting on an arm whose pooled SR on seen
pairs is below `converged_sr` is `inconclusive (under-trained)` - the parts are still shown, never a silent verdict.
"""
from __future__ import annotations

from dataclasses import dataclass

HOLDS, FAILS, INCONCLUSIVE = "holds", "fails", "inconclusive"
UNDER_TRAINED, MISSING = "inconclusive (under-trained)", "inconclusive (missing arms)"
ZERO_SHOT = ("unseen_pairs", "unseen_scenes")


@dataclass(frozen=True)
class Part:
    kind: str  # success | spl | gap | adv_sr_minus_spl (stats.episode_value)
    a: str
    b: str | None
    split: str
    test: str  # beats | close | not_worse

    @property
    def key(self) -> str:
        return diff_key(self.kind, self.a, self.b, self.split)

    def text(self) -> str:
        what = {"success": "SR", "spl": "SPL", "gap": "SR-SPL gap", "adv_sr_minus_spl": "SR lead - SPL lead"}[self.kind]
        rel = {"beats": ">", "close": "~", "not_worse": "nearly matched by"}[self.test]
        rhs = self.b if self.b is not None else "0"
        return f"{what} {self.a} {rel} {rhs} on {self.split}"


def diff_key(kind: str, a: str, b: str | None, split: str) -> str:
    return f"{kind}:{a}-{b or ''}@{split}"


def _both(kind_a: str, kind_b: str, a: str, b: str, splits, test: str) -> list[Part]:
    return [Part(k, a, b, s, test) for s in splits for k in (kind_a, kind_b)]


CLAIMS: list[dict] = [
    {"id": 1, "text": "BC beats PPO on seen pairs (SR and SPL)", "arms": ("ppo", "bc"),
     "parts": _both("success", "spl", "bc", "ppo", ["seen_pairs"], "beats")},
    {"id": 2, "text": "PPO beats BC on unseen pairs and unseen scenes, more in SR than in SPL", "arms": ("ppo", "bc"),
     "parts": _both("success", "spl", "ppo", "bc", ZERO_SHOT, "beats")
     + [Part("adv_sr_minus_spl", "ppo", "bc", s, "beats") for s in ZERO_SHOT]},
    {"id": 3, "text": "augmented BC nearly matches PPO in SPL but not in SR (unseen pairs, unseen scenes)",
     "arms": ("ppo", "bc_aug"),
     "parts": [p for s in ZERO_SHOT for p in (Part("spl", "ppo", "bc_aug", s, "not_worse"),
                                              Part("success", "ppo", "bc_aug", s, "beats"))]},
    {"id": 4, "text": "BC's SR ~ SPL while PPO's SPL < SR (its SR-SPL gap exceeds BC's)", "arms": ("ppo", "bc"),
     "parts": [p for s in ("seen_pairs", *ZERO_SHOT) for p in (Part("gap", "bc", None, s, "close"),
                                                                 Part("gap", "ppo", "bc", s, "beats"))]},
    {"id": 5, "text": "more training scenes (4 vs 1) help on unseen scenes and hurt on unseen pairs (PPO and BC, SR)",
     "arms": ("ppo", "ppo_1scene", "bc", "bc_1scene"),
     "parts": [Part("success", four, one, "unseen_scenes", "beats") for four, one in (("ppo", "ppo_1scene"),
                                                                                        ("bc", "bc_1scene"))]
     + [Part("success", one, four, "unseen_pairs", "beats") for four, one in (("ppo", "ppo_1scene"),
                                                                              ("bc", "bc_1scene"))]},
]


def needed_diffs() -> list[Part]:
    """Every comparison the claims (and the proposals' lines) need: what the results builder computes."""
    parts = {p.key: p for c in CLAIMS for p in c["parts"]}
    for base, new in (("ppo", "ppo_maxent"), ("bc", "bc_noisy")):
        for s in ZERO_SHOT:
            for k in ("success", "spl"):
                p = Part(k, new, base, s, "beats")
                parts[p.key] = p
    return list(parts.values())


def test_ci(test: str, lo: float, hi: float, margin: float) -> str:
    inside = -margin <= lo and hi <= margin
    if test == "beats":
        return HOLDS if lo > 0 else FAILS if hi < 0 or inside else INCONCLUSIVE
    if test == "close":
        return HOLDS if inside else FAILS if lo > margin or hi < -margin else INCONCLUSIVE
    if test == "not_worse":
        return HOLDS if hi <= margin else FAILS if lo > margin else INCONCLUSIVE
    raise ValueError(f"unknown test {test!r}")


def seen_sr(results: dict, arm: str) -> float | None:
    try:
        return float(results["arms"][arm]["pooled"]["seen_pairs"]["success"]["mean"])
    except (KeyError, TypeError):
        return None


def judge(claim: dict, results: dict, converged_sr: float, margin: float) -> dict:
    missing = [a for a in claim["arms"] if a not in results.get("arms", {})]
    under = [a for a in claim["arms"] if a not in missing and (seen_sr(results, a) or 0.0) < converged_sr]
    parts, outcomes = [], []
    for p in claim["parts"]:
        d = results.get("diffs", {}).get(p.key)
        if d is None:
            parts.append({"part": p.text(), "key": p.key, "test": p.test, "result": INCONCLUSIVE, "diff": None})
            outcomes.append(INCONCLUSIVE)
            continue
        r = test_ci(p.test, d["ci"][0], d["ci"][1], margin)
        parts.append({"part": p.text(), "key": p.key, "test": p.test, "result": r, "diff": d["mean"], "ci": d["ci"]})
        outcomes.append(r)
    if missing:
        verdict = MISSING
    elif under:
        verdict = UNDER_TRAINED
    elif any(o == FAILS for o in outcomes):
        verdict = FAILS
    elif all(o == HOLDS for o in outcomes):
        verdict = HOLDS
    else:
        verdict = INCONCLUSIVE
    return {"id": claim["id"], "claim": claim["text"], "verdict": verdict, "missing": missing,
            "under_trained": {a: seen_sr(results, a) for a in under}, "parts": parts}


def all_verdicts(results: dict, converged_sr: float = 0.8, margin: float = 0.05) -> list[dict]:
    return [judge(c, results, converged_sr, margin) for c in CLAIMS]
