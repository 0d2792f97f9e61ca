"""bench/fuzz.py, short: hostile messages on every key the learner and nav-eval listen to, while a real tiny run
trains (three real processes on loopback). Nothing crashes, nothing hostile is used, every message the learner
got is counted by reason in its log.jsonl, and training goes on."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_fuzz_short_nothing_accepted_nothing_crashes(tmp_path):
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "fuzz.py"), "--messages", "1200", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["sent"] >= 1200 and r["accepted_bad"] == 0 and r["crashes"] == 0, r
    assert r["updates_during_fuzz"] > 0
    by = r["rejected_by_reason"]
    # every hostile message the learner received is accounted for, by its reason
    assert sum(by.values()) == r["sent_by_target"]["learner"], (by, r["sent_by_target"])
    for reason in ("garbage", "truncated", "schema", "run", "nonfinite", "range", "meta", "sender"):
        assert by.get(f"rejected_{reason}", 0) > 0, (reason, by)
    assert by.get("dropped_stale", 0) > 0 and by.get("dropped_unknown", 0) > 0
    assert r["rejected_eval"] > 0  # nav-eval counted the hostile announcements (its exit line)
    log = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert log[-1]["rejected"] == sum(v for k, v in by.items() if k.startswith("rejected_"))
