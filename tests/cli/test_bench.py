"""The benchmarks keep running and keep printing their JSON (speeds are read by people, not asserted;
their consistency is)."""
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_sim_bench_prints_json_last_line():
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "sim.py"), "--envs", "2", "--steps", "20", "--episodes", "4",
                          "--res", "16", "--cold-goals", "4", "--cold-scenes", "2", "--cold-steps", "20"],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    rates = ("sim_steps_per_s", "embree_frames_per_s", "sim_steps_per_s_32", "embree_frames_per_s_32", "cold_steps_per_s")
    for k in rates + ("ratio", "ratio_32", "cold_ratio"):
        assert isinstance(row[k], float) and math.isfinite(row[k]) and row[k] > 0, (k, row.get(k))
    # Each ratio is the quotient of the reported rates (to their rounding), not a number of its own.
    assert row["ratio"] == pytest.approx(row["sim_steps_per_s"] / row["embree_frames_per_s"], abs=1.5e-3)
    assert row["ratio_32"] == pytest.approx(row["sim_steps_per_s_32"] / row["embree_frames_per_s_32"], abs=1.5e-3)
    assert row["cold_ratio"] == pytest.approx(row["cold_steps_per_s"] / row["sim_steps_per_s"], abs=1.5e-3)
    # The cold run drew from the split it built: its goals, its scenes, every field from the store.
    assert row["cold_goals"] == 4 and row["cold_scenes"] == 2 and row["cold_fields_computed"] == 0
    assert row["cold_episodes_finished"] > 0 and row["cold_store_mib"] > 0


def test_expert_bench_prints_json_last_line():
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "expert.py"), "--scenes", "1", "--episodes", "2"],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    assert row["episodes"] == 2 and 0.0 <= row["spl"] <= row["success"] <= 1.0


def test_e2e_bench_prints_json_last_line(tmp_path, shared_data):
    """Tiny sizes on a one-scene dataset: a learner, 2 spawned workers and the single-process trainer, one timed
    update each; the service warm (the dataset's field store) and cold (none) in the same run."""
    from nav_common.cli.dataset import main

    ds = tmp_path / "ds"
    assert main(["build", "--out", str(ds), "--train-scenes", str(shared_data / "van-gogh-room.navmesh"),
                 "--unseen-scenes", "0", "--train", "6", "--seen", "1", "--unseen", "1", "--aug", "0"]) == 0
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "e2e.py"), "--rounds", "1", "--updates", "1",
                          "--warmup", "1", "--envs", "2", "--T", "8", "--epochs", "1", "--res", "16", "--hidden", "32",
                          "--dataset", str(ds)], capture_output=True, text=True, timeout=300, check=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    assert {"sps_single", "sps_distributed", "pipeline_bound_sps", "ratio", "chunk_path_share"} <= set(row)
    assert row["sps_single"] > 0 and row["sps_distributed"] > 0 and 0 < row["chunk_path_share"] < 1
    assert abs(row["ratio"] - row["sps_distributed"] / row["pipeline_bound_sps"]) < 1e-3 * row["ratio"] + 1e-6
    # The update's speed-up is the quotient of the two timings of the same update in the same run.
    assert row["t_train"] > 0 and row["t_train_reference"] > 0
    assert row["update_speedup"] == pytest.approx(row["t_train_reference"] / row["t_train"], rel=1e-3)
    assert 0 < row["t_train_cpu"] and 0 < row["t_train_reference_cpu"]
    assert row["update_speedup_cpu"] == pytest.approx(row["t_train_reference_cpu"] / row["t_train_cpu"], rel=1e-3)
    # Warm: every goal field came from the store; cold: the workers fast-marched them (a counter that can fail).
    assert row["train_episodes"] == 6 and row["distributed_update"]["fields_computed"] == 0
    assert row["distributed_update_cold"]["fields_computed"] > 0
    assert row["sps_warm_over_cold"] == pytest.approx(row["sps_distributed"] / row["sps_distributed_cold"], rel=1e-3)


def test_gpu_bench_runs_on_cpu_and_prints_json_last_line():
    """bench/gpu.py on the CPU with tiny counts: both models (the paper preset at its smallest camera), stages,
    peak memory; samples_per_s is samples / update_s."""
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "gpu.py"), "--device", "cpu", "--T", "4", "--envs",
                          "2", "--paper-T", "2", "--paper-envs", "2", "--paper-res", "64", "--epochs", "1",
                          "--minibatches", "1", "--reps", "1"], capture_output=True, text=True, timeout=600,
                         check=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    assert row["device"] == "cpu" and set(row["models"]) == {"bench", "paper"}
    assert row["models"]["paper"]["policy"]["encoder"] == "resnet50" and row["models"]["paper"]["policy"]["rnn"] == "lstm"
    for m in row["models"].values():
        assert m["samples_per_s"] == pytest.approx(m["samples"] / m["update_s"], rel=1e-2)
        assert set(m["stages_ms"]) == {"h2d", "forward", "backward", "optimizer", "export"}
        assert all(v >= 0 for v in m["stages_ms"].values()) and m["stages_ms"]["backward"] > 0
        assert m["peak_rss_mib"] > 0
    bad = subprocess.run([sys.executable, str(ROOT / "bench" / "gpu.py"), "--device", "tpu"], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and "--device 'tpu'" in bad.stderr and "Traceback" not in bad.stderr
