"""The benchmarks keep running and keep printing their JSON (numbers are read by people, not asserted)."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_sim_bench_prints_json_last_line():
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "sim.py"), "--envs", "2", "--steps", "20", "--episodes", "4",
                          "--res", "16"], capture_output=True, text=True, timeout=300, check=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    assert {"sim_steps_per_s", "embree_frames_per_s", "ratio"} <= set(row)
    assert row["sim_steps_per_s"] > 0 and row["embree_frames_per_s"] > 0
    assert abs(row["ratio"] - row["sim_steps_per_s"] / row["embree_frames_per_s"]) < 2e-3


def test_expert_bench_prints_json_last_line():
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "expert.py"), "--scenes", "1", "--episodes", "2"],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    assert row["episodes"] == 2 and 0.0 <= row["spl"] <= row["success"] <= 1.0


def test_e2e_bench_prints_json_last_line():
    """Tiny sizes: a learner, 2 spawned workers and the single-process trainer, one timed update each."""
    out = subprocess.run([sys.executable, str(ROOT / "bench" / "e2e.py"), "--rounds", "1", "--updates", "1",
                          "--warmup", "1", "--envs", "2", "--T", "8", "--epochs", "1", "--res", "16", "--hidden", "32"],
                         capture_output=True, text=True, timeout=300, check=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    assert {"sps_single", "sps_distributed", "pipeline_bound_sps", "ratio", "chunk_path_share"} <= set(row)
    assert row["sps_single"] > 0 and row["sps_distributed"] > 0 and 0 < row["chunk_path_share"] < 1
    assert abs(row["ratio"] - row["sps_distributed"] / row["pipeline_bound_sps"]) < 1e-3 * row["ratio"] + 1e-6
