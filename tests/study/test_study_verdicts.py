"""The claim tests on synthetic per-episode rows: every verdict outcome (holds / fails / inside band / inconclusive,
and the gates: one seed, not converged, missing arms), Holm's correction, the clustered interval, the plateau test."""
from __future__ import annotations

import numpy as np
import pytest

from nav_learner.study import inference, stats
from nav_learner.study.claims import CLAIMS, parts_of
from nav_learner.study.verdicts import (FAILS, HOLDS, INCONCLUSIVE, INSIDE_BAND, MISSING, NOT_CONVERGED, ONE_SEED,
                                        all_verdicts, compute_diffs, judge)

TRAIN, VAL = [f"train{i}" for i in range(4)], [f"val{i}" for i in range(3)]
ONE_SCENE = ("ppo_1scene", "bc_1scene", "ppo_1scene_ps", "bc_1scene_tot")
# (SR, path efficiency l / max(p, l) of a success) per arm and split: a world in which every claim of the paper is true
PAPER_WORLD = {
    "ppo": {"seen_pairs": (0.80, 0.8), "unseen_pairs": (0.88, 0.8), "unseen_scenes": (0.80, 0.8)},
    "bc": {"seen_pairs": (0.90, 1.0), "unseen_pairs": (0.50, 1.0), "unseen_scenes": (0.55, 1.0)},
    "bc_aug": {"seen_pairs": (1.00, 1.0), "unseen_pairs": (0.71, 1.0), "unseen_scenes": (0.64, 1.0)},
    **{a: {"seen_pairs": (0.99, 0.8), "unseen_pairs": (0.97, 0.8), "unseen_scenes": (0.65, 0.8)}
       for a in ("ppo_1scene", "ppo_1scene_ps")},
    **{a: {"seen_pairs": (1.00, 1.0), "unseen_pairs": (0.65, 1.0), "unseen_scenes": (0.40, 1.0)}
       for a in ("bc_1scene", "bc_1scene_tot")},
}


def world(spec: dict, seeds=(0, 1, 2), n: int = 150, scene_sr: dict | None = None) -> dict:
    """Per-episode rows {arm: {seed: {split: {key: row}}}}. Within a seed one uniform per episode decides every
    arm (success = u < SR: arms agree on the easy episodes, as real ones do); seeds draw their own. The 1-scene arms
    run only the first training scene's pairs. scene_sr: per-scene SR offsets (a scene effect)."""
    rows: dict = {}
    for seed in seeds:
        rng = np.random.default_rng(100 + seed)
        u = {(sp, sc, i): rng.random() for sp in spec[next(iter(spec))]
             for sc in (VAL if sp == "unseen_scenes" else TRAIN) for i in range(n)}
        for arm, splits in spec.items():
            for split, (sr, eff) in splits.items():
                scenes = VAL if split == "unseen_scenes" else TRAIN[:1] if arm in ONE_SCENE else TRAIN
                out = rows.setdefault(arm, {}).setdefault(seed, {}).setdefault(split, {})
                for sc in scenes:
                    p = sr + (scene_sr or {}).get(sc, 0.0)
                    for i in range(n):
                        s = float(u[(split, sc, i)] < p)
                        out[f"{sc}|{i}"] = {"success": s, "spl": s * eff}
    return rows


def results_of(rows: dict, claim: int | None = None, **extra) -> dict:
    """Diffs of every claim's parts (or only claim index `claim`'s: faster)."""
    diffs = compute_diffs(rows, seed=0, resamples=1000, parts=None if claim is None else parts_of(CLAIMS[claim]))
    arms = {a: {"converged": True} for a in rows}
    return {"arms": arms, "diffs": diffs, "expert_gap": {s: 0.02 for s in ("seen_pairs", "unseen_pairs",
                                                                          "unseen_scenes")}, **extra}


def verdict_of(res: dict, cid: str) -> dict:
    return next(v for v in all_verdicts(res, margin=0.05) if v["id"] == cid)


@pytest.fixture(scope="module")
def paper_world() -> dict:
    return results_of(world(PAPER_WORLD, n=300))


def test_every_claim_holds_in_a_world_where_the_paper_is_right(paper_world):
    for v in all_verdicts(paper_world, margin=0.05):
        assert v["verdict"] == HOLDS, (v["id"], [(p["part"], p["result"], p.get("ci")) for p in v["parts"]])
        assert all(p["result"] == HOLDS for p in v["parts"])


def test_one_seed_is_inconclusive_whatever_the_numbers():
    res = results_of(world(PAPER_WORLD, seeds=(0,)), claim=0)
    v = verdict_of(res, "1")
    assert v["verdict"] == ONE_SEED and v["as_if"] == HOLDS  # the numbers would hold: the gate decided


def test_unconverged_and_missing_arms_gate_the_verdict(paper_world):
    res = {**paper_world, "arms": {**paper_world["arms"], "ppo": {"converged": False,
                                                                    "convergence": {"reason": "still rising"}}}}
    v = verdict_of(res, "2")
    assert v["verdict"] == NOT_CONVERGED and v["unconverged"] == {"ppo": "still rising"}
    res = {**paper_world, "arms": {a: x for a, x in paper_world["arms"].items() if a != "bc_aug"}}
    assert verdict_of(res, "3")["verdict"] == MISSING and verdict_of(res, "1")["verdict"] == HOLDS


def claim1(spec: dict, n: int = 150) -> dict:
    rows = world({a: {"seen_pairs": spec[a]} for a in ("ppo", "bc")}, n=n)
    return judge(CLAIMS[0], {"arms": {"ppo": {}, "bc": {}}, "diffs": compute_diffs(rows, resamples=1000)})


def test_reversed_effect_fails():
    v = claim1({"ppo": (0.8, 0.8), "bc": (0.55, 1.0)})  # BC's SPL 0.55 < PPO's 0.64
    assert v["verdict"] == FAILS and v["parts"][0]["result"] == FAILS and v["parts"][0]["ci"][1] < 0


def test_an_effect_inside_the_margin_band_is_never_holds():
    # BC's SPL exactly PPO's: a tight CI around 0 is shown equivalence, so "BC > PPO" fails
    v = claim1({"ppo": (0.8, 0.8), "bc": (0.8, 0.8)}, n=200)
    p = v["parts"][0]
    assert -0.05 <= p["ci"][0] and p["ci"][1] <= 0.05 and p["result"] == INSIDE_BAND and v["verdict"] == FAILS
    # a significant but sub-margin lead (CI above 0, mean below m) is not "holds" either
    q = list(np.linspace(0.01, 0.07, 1001))
    out = inference.judge_parts([{"test": "beats", "mean": 0.035, "ci": [0.012, 0.068], "q": q, "margin": 0.05}])
    assert out == [INCONCLUSIVE]


def test_a_quantity_the_paper_does_not_state_is_reported_and_decides_nothing():
    # BC leads in SPL (the claim) while PPO leads in SR: claim 1's SR part fails, shown, and the claim still holds
    v = claim1({"ppo": (0.95, 0.7), "bc": (0.85, 1.0)})
    spl, sr = v["parts"]
    assert spl["result"] == HOLDS and sr["result"] == FAILS and sr["decides"] is False and sr["ci"][1] < 0
    assert v["verdict"] == HOLDS
    assert sr["p_fail_holm"] == pytest.approx(sr["p_fail"])  # its own family: the claim's correction is not diluted
    # every other part is a statement of the paper, and decides
    assert all(p.decides for c in CLAIMS[1:] for p in parts_of(c))


def test_too_few_episodes_is_inconclusive():
    bc, ppo = [1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 0]  # SPL 0.58 vs 0.4
    rows = {"bc": {}, "ppo": {}}
    for seed in (0, 1, 2):
        rows["bc"][seed] = {"seen_pairs": {f"t|{i}": {"success": s, "spl": s} for i, s in enumerate(bc)}}
        rows["ppo"][seed] = {"seen_pairs": {f"t|{i}": {"success": s, "spl": 0.8 * s} for i, s in enumerate(ppo)}}
    v = judge(CLAIMS[0], {"arms": {"ppo": {}, "bc": {}}, "diffs": compute_diffs(rows, resamples=1000)})
    p = v["parts"][0]
    assert p["diff"] == pytest.approx(7 / 12 - 0.4) and p["ci"][0] < 0 < p["ci"][1] and v["verdict"] == INCONCLUSIVE


def test_holm_keeps_one_weak_part_of_many_from_breaking_a_claim():
    assert inference.holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert inference.holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    # three parts each reversed at one-sided p ~ 0.015 (p_fail 0.03 < 0.05 alone; Holm: 0.09, 0.06, 0.03 -> one fails)
    q = list(np.quantile(np.random.default_rng(0).normal(-0.1, 0.1 / 2.17, 200_000), stats.QUANTILES))
    part = {"test": "beats", "mean": -0.1, "ci": [float(q[25]), float(q[975])], "q": q, "margin": 0.05}
    alone = inference.judge_parts([dict(part)])
    assert alone == [FAILS]
    many = inference.judge_parts([dict(part) for _ in range(3)])
    assert many.count(FAILS) == 0  # equal p-values: Holm rejects all or none; 3 x 0.03 > 0.05
    strong = {**part, "q": [x - 0.2 for x in q], "mean": -0.3}
    assert inference.judge_parts([dict(part), dict(part), strong]).count(FAILS) == 1


def test_claim_four_margin_is_scaled_to_the_experts_gap(paper_world):
    # BC's paths 3 % longer than shortest: a gap of ~0.015 on unseen pairs; inside 2 x an expert gap of 0.02
    spec = {**PAPER_WORLD, "bc": {**PAPER_WORLD["bc"], "unseen_pairs": (0.5, 0.97)}}
    res = results_of(world(spec), claim=3)
    v = verdict_of(res, "4")
    assert v["parts"][0]["margin"] == pytest.approx(0.04) and v["parts"][0]["result"] == HOLDS
    v = verdict_of({**res, "expert_gap": {"unseen_pairs": 0.001, "seen_pairs": 0.001, "unseen_scenes": 0.001}}, "4")
    assert v["parts"][0]["margin"] == pytest.approx(0.02)  # the floor
    spec = {**PAPER_WORLD, "bc": {**PAPER_WORLD["bc"], "unseen_pairs": (0.9, 0.8)}}  # BC wanders: gap 0.18
    assert verdict_of(results_of(world(spec), claim=3), "4")["verdict"] == FAILS


def test_clustered_interval_is_wider_when_scenes_differ():
    spec = {"ppo": {"unseen_scenes": (0.5, 1.0)}}
    rows = world(spec, seeds=(0, 1, 2), n=100, scene_sr={"val0": -0.4, "val1": 0.0, "val2": 0.4})
    groups = {s: stats.group_by_scene({k: r["success"] for k, r in v["unseen_scenes"].items()})
              for s, v in rows["ppo"].items()}
    naive = stats.hier_boot([(1.0, groups)], cluster=False, resamples=2000)
    clustered = stats.hier_boot([(1.0, groups)], cluster=True, resamples=2000)
    assert clustered["mean"] == pytest.approx(naive["mean"])
    w = lambda d: d["ci"][1] - d["ci"][0]  # noqa: E731
    assert w(clustered) > 2 * w(naive)  # the scene effect dominates: three scenes are three draws, not 300
    flat = world(spec, seeds=(0, 1, 2), n=100)  # no scene effect: clustering costs little
    g2 = {s: stats.group_by_scene({k: r["success"] for k, r in v["unseen_scenes"].items()}) for s, v in flat["ppo"].items()}
    assert w(stats.hier_boot([(1.0, g2)], cluster=True)) < 1.6 * w(stats.hier_boot([(1.0, g2)], cluster=False))


def test_seed_level_resampling_widens_the_interval():
    spec = {"ppo": {"seen_pairs": (0.7, 1.0)}}
    rows = world(spec, seeds=(0, 1, 2), n=100)
    g = {s: stats.group_by_scene({k: r["success"] + 0.1 * s for k, r in v["seen_pairs"].items()})
         for s, v in rows["ppo"].items()}  # seed offsets 0, 0.1, 0.2: a seed effect
    three = stats.hier_boot([(1.0, g)], cluster=False)
    one = stats.hier_boot([(1.0, {0: g[0]})], cluster=False)
    assert three["ci"][1] - three["ci"][0] > 2 * (one["ci"][1] - one["ci"][0]) and three["seeds"] == 3
    assert three["ci_seed_t"][0] < three["ci"][0]  # the t-interval over 3 seed means is the wider reading


def test_lead_difference_across_splits_is_the_difference_of_means():
    part = next(p for p in parts_of(CLAIMS[1]) if p.minus_split)
    rows = world({k: PAPER_WORLD[k] for k in ("ppo", "bc")})
    d = compute_diffs(rows, resamples=500, parts=[part])[part.key]
    lead = lambda sp: np.mean([np.mean([rows["ppo"][s][sp][k]["success"] - rows["bc"][s][sp][k]["success"]  # noqa
                                         for k in rows["ppo"][s][sp]]) for s in rows["ppo"]])
    assert d["mean"] == pytest.approx(lead("unseen_pairs") - lead("unseen_scenes"), abs=1e-9)


def test_mcnemar_exact():
    assert inference.mcnemar(0, 0) == 1.0
    assert inference.mcnemar(10, 0) == pytest.approx(2 * 0.5 ** 10)
    assert inference.mcnemar(7, 3) == pytest.approx(0.34375)


def test_plateau():
    x = list(range(0, 100, 10))
    rising = [0.1 * i / 10 + 0.3 for i in x]
    r = inference.plateau(x, rising, k=4, delta=0.03)
    assert not r["converged"] and "rising" in r["reason"]
    flat = [0.5, 0.7, 0.8, 0.85, 0.84, 0.86, 0.85, 0.84, 0.86, 0.85]
    r = inference.plateau(x, flat, k=4, delta=0.03)
    assert r["converged"] and r["last_k_mean"] == pytest.approx(0.85)
    dropped = [0.5, 0.9, 0.92, 0.91, 0.9, 0.75, 0.76, 0.74, 0.75, 0.76]
    r = inference.plateau(x, dropped, k=4, delta=0.03)
    assert not r["converged"] and "below the best" in r["reason"]
    assert not inference.plateau(x[:2], flat[:2], k=3, delta=0.03)["converged"]


# the first small run's PPO curve (seed 0, apartment unseen scenes; mean SR over the splits per checkpoint): the k = 4
# test passed it at 800K env steps
PPO_CURVE = ([76_800.0 * i for i in range(11)] + [800_768.0],
             [0.0, 0.321, 0.567, 0.636, 0.731, 0.782, 0.787, 0.852, 0.889, 0.873, 0.9, 0.903])


def test_plateau_over_the_second_half_catches_a_slow_rise():
    x, y = PPO_CURVE
    assert inference.plateau(x, y, k=4, delta=0.03)["converged"]
    r = inference.plateau(x, y, k=4, delta=0.03, half=True)
    assert r["window"] == 6 and not r["converged"] and "rising" in r["reason"]
    assert r["last_k_mean"] == pytest.approx(sum(y[-4:]) / 4)  # the final number stays the last-k mean
    # a long flat tail passes; a short curve keeps the window at k
    flat = [0.0, 0.4, 0.6, 0.8, 0.85, 0.86, 0.84, 0.85, 0.86, 0.85, 0.84, 0.86, 0.85, 0.86]
    r = inference.plateau(list(range(len(flat))), flat, k=4, delta=0.03, half=True)
    assert r["window"] == 7 and r["converged"]
    assert inference.plateau(list(range(6)), flat[8:], k=4, delta=0.03, half=True)["window"] == 4


def test_the_report_reads_a_plateau_more_strictly_beside_the_test():
    from nav_learner.study.report import stricter_check

    x, y = PPO_CURVE  # the k = 4 test passes a slow rise that a 6-point slope sees
    c = {**inference.plateau(x, y, k=4, delta=0.03), "curve": [list(p) for p in zip(x, y)]}
    assert c["converged"]
    line = stricter_check(c)
    gain = sum(y[-4:]) / 4 - sum(y[-8:-4]) / 4
    assert line == f"last 6: still rising; gain on the previous 4: {gain:+.3f}" and gain > 0.1
    flat = [0.5, 0.7, 0.8, 0.85, 0.84, 0.86, 0.85, 0.84, 0.86, 0.85]
    c = {**inference.plateau(list(range(10)), flat, k=4, delta=0.03), "curve": [[i, v] for i, v in enumerate(flat)]}
    assert stricter_check(c) == "last 6: plateau; gain on the previous 4: +0.013"  # 0.85 - 0.8375
    assert stricter_check({"k": 4, "curve": [[0, 0.1], [1, 0.2]]}) == "-"  # too short to say more than the test
