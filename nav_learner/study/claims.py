"""The paper's five claims, each as it states it: one primary test (which may be the conjunction of a few parts: it
holds only when every one of them holds, an intersection-union test that needs no multiplicity correction) and the
claim's other statements as secondary parts, reported and able to break the claim (Holm-corrected). A quantity the
paper does not state (claim 1's SR lead) is a `reported` part: shown with its own test, never deciding the claim.

Sources in the paper (Results section): (1) "BC achieves about 96 % SPL and success rate, outperforming PPO by 13 %
in SPL" on seen pairs; (2) "PPO consistently outperforms BC in both zero-shot tasks and across two evaluation
metrics, especially when generalizing to unseen (s0, g) pairs"; (3) augmented BC reaches "nearly 100 % on seen
(s0, g) pairs", "additional training data also improves BC's zero-shot performance", and "still falls
significantly behind PPO in success rate but nearly matches its performance in terms of SPL"; (4) "BC and augmented
BC have equal SPL and success rate" while "PPO's SPL is lower than its success rate"; (5) "training on more scenes
facilitates the generalization to unseen scenes, but reduces the generalization performance on unseen (s0, g) and
memorization performance on seen (s0, g)", and at 1 and 4 scenes alike "BC outperforms PPO in memorization, while
PPO outperforms BC in generalization". Claim 5 is judged twice: 1 vs 4 scenes at equal total experience
(ppo_1scene: PPO's env steps; bc_1scene_tot: BC's gradient steps) and at equal per-scene experience (ppo_1scene_ps:
1/N of the env steps; bc_1scene: the same epochs over its one scene's demos).
"""
from __future__ import annotations

from dataclasses import dataclass

PAIRS, SCENES, SEEN = "unseen_pairs", "unseen_scenes", "seen_pairs"
ZERO_SHOT = (PAIRS, SCENES)


@dataclass(frozen=True)
class Part:
    kind: str  # success | spl | gap (SR - SPL of one episode: S * (1 - l / max(p, l)))
    a: str
    b: str | None  # None: a quantity of arm a alone
    split: str
    test: str  # beats | close | exceeds (nav_learner.study.inference)
    minus_split: str | None = None  # the lead on `split` minus the lead on this split
    cluster: bool = False  # scenes resampled (a claim about scenes, or a split of few scenes)
    threshold: float | None = None  # exceeds: the level (None: 1 - margin)
    margin_rule: str = "margin"  # margin | expert_gap (claim 4: scaled to the expert's own SR - SPL gap)
    decides: bool = True  # False: the paper does not state it; shown, never breaks or makes the claim

    @property
    def key(self) -> str:
        s = self.split + (f"-{self.minus_split}" if self.minus_split else "")
        return f"{self.kind}:{self.a}-{self.b or ''}@{s}" + ("|scenes" if self.cluster else "")

    @property
    def arms(self) -> tuple[str, ...]:
        return (self.a,) if self.b is None else (self.a, self.b)

    def text(self) -> str:
        what = {"success": "SR", "spl": "SPL", "gap": "SR-SPL gap"}[self.kind]
        if self.b is None:
            lhs = f"{what} of {self.a}"
            rhs = {"close": "0", "exceeds": "1 - m" if self.threshold is None else f"{self.threshold:g}"}[self.test]
            rel = {"close": "~", "exceeds": ">"}[self.test]
            where = self.split
        elif self.minus_split:
            lhs, rel, rhs = f"{what} lead of {self.a} over {self.b} on {self.split}", ">", f"that on {self.minus_split}"
            where = None
        else:
            lhs, rel, rhs, where = f"{what} {self.a}", {"beats": ">", "close": "~"}[self.test], self.b, self.split
        return f"{lhs} {rel} {rhs}" + (f" on {where}" if where else "") + (" (scene-clustered)" if self.cluster else "")


def _p(kind, a, b, split, test, **kw) -> Part:
    return Part(kind, a, b, split, test, cluster=kw.pop("cluster", split == SCENES), **kw)


def _scenes_claim(cid: str, label: str, ppo1: str, bc1: str) -> dict:
    c = dict(cluster=True)
    return {"id": cid, "text": f"more training scenes (4 vs 1, {label}) help on unseen scenes and hurt on unseen and "
                               "seen pairs; with 1 scene BC > PPO on seen pairs and PPO > BC zero-shot",
            "primary": [_p("success", "ppo", ppo1, SCENES, "beats", **c), _p("success", "bc", bc1, SCENES, "beats", **c)],
            "secondary": [_p("success", ppo1, "ppo", PAIRS, "beats", **c), _p("success", bc1, "bc", PAIRS, "beats", **c),
                          _p("success", ppo1, "ppo", SEEN, "beats", **c), _p("success", bc1, "bc", SEEN, "beats", **c),
                          _p("spl", bc1, ppo1, SEEN, "beats"), _p("success", ppo1, bc1, PAIRS, "beats"),
                          _p("success", ppo1, bc1, SCENES, "beats")]}


CLAIMS: list[dict] = [
    {"id": "1", "text": "BC beats PPO in SPL on seen pairs (the paper: by 13 points)",
     "primary": [_p("spl", "bc", "ppo", SEEN, "beats")],
     "secondary": [_p("success", "bc", "ppo", SEEN, "beats", decides=False)]},  # the paper states no SR lead
    {"id": "2", "text": "PPO beats BC in SR on unseen pairs and unseen scenes, its lead larger on unseen pairs",
     "primary": [_p("success", "ppo", "bc", s, "beats") for s in ZERO_SHOT],
     "secondary": [_p("success", "ppo", "bc", PAIRS, "beats", minus_split=SCENES, cluster=True),
                   *[_p("spl", "ppo", "bc", s, "beats") for s in ZERO_SHOT]]},
    {"id": "3", "text": "augmented BC: ~1 on seen pairs and better than BC zero-shot, ~ PPO in SPL but < PPO in SR",
     "primary": [_p("success", "ppo", "bc_aug", PAIRS, "beats"), _p("spl", "ppo", "bc_aug", PAIRS, "close")],
     "secondary": [_p("success", "ppo", "bc_aug", SCENES, "beats"), _p("spl", "ppo", "bc_aug", SCENES, "close"),
                   _p("success", "bc_aug", None, SEEN, "exceeds"),
                   *[_p("success", "bc_aug", "bc", s, "beats") for s in ZERO_SHOT]]},
    {"id": "4", "text": "BC's and augmented BC's SR ~ SPL (within the expert's own SR-SPL gap), PPO's SPL < SR",
     "primary": [_p("gap", a, None, PAIRS, "close", margin_rule="expert_gap") for a in ("bc", "bc_aug")],
     "secondary": [*[_p("gap", a, None, s, "close", margin_rule="expert_gap") for a in ("bc", "bc_aug")
                     for s in (SEEN, SCENES)], *[_p("gap", "ppo", "bc", s, "beats") for s in ZERO_SHOT]]},
    _scenes_claim("5", "equal total experience", "ppo_1scene", "bc_1scene_tot"),
    _scenes_claim("5b", "equal per-scene experience", "ppo_1scene_ps", "bc_1scene"),
]


def parts_of(claim: dict) -> list[Part]:
    return [*claim["primary"], *claim["secondary"]]


def arms_of(claim: dict) -> list[str]:
    return sorted({a for p in parts_of(claim) for a in p.arms})


def needed_parts() -> list[Part]:
    """Every comparison the claims (and the reported-only proposal / ablation lines) need."""
    out = {p.key: p for c in CLAIMS for p in parts_of(c)}
    for new, base in REPORTED:
        for s in ZERO_SHOT:
            for k in ("success", "spl"):
                p = _p(k, new, base, s, "beats")
                out[p.key] = p
    return list(out.values())


REPORTED = (("ppo_maxent", "ppo"), ("bc_noisy", "bc"), ("ppo_mc", "ppo"), ("ppo_absgoal", "ppo"),
            ("ppo_nodist", "ppo"), ("bc_hindsight", "bc"))  # proposals and ablations: not the paper's claims, reported


def episode_value(kind: str, row: dict) -> float:
    s, spl = float(row["success"]), float(row["spl"])
    return {"success": s, "spl": spl, "gap": s - spl}[kind]
