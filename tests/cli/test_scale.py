"""bench/scale.py's model: the terms add up, each bends where the README says, and wire sizes are real."""
import pytest

from bench.scale import Costs, predict, wire_sizes


def test_model_terms_and_bends():
    c = Costs()
    few, many = predict(c, 2, B=16, T=128, gpu_speedup=30), predict(c, 1024, B=16, T=128, gpu_speedup=30)
    assert few["bound"] == "collect" and many["bound"] in ("update", "ingest")
    terms = ("bcast_s", "collect_s", "ingest_s", "update_s")
    assert many["cycle_s"] == pytest.approx(sum(many[k] for k in terms), abs=1e-3)
    assert many["sps"] < many["actor_bound_sps"]  # synchronous: never better than the actors alone
    # rack routers cut the learner's weight fan-out; more ranks cut the update
    assert predict(c, 256, 16, 128, rack_size=32)["bcast_s"] < predict(c, 256, 16, 128)["bcast_s"] / 10
    assert predict(c, 256, 16, 128, ranks=4)["update_s"] < predict(c, 256, 16, 128)["update_s"] / 3


def test_wire_sizes_are_the_encoded_messages():
    s = wire_sizes(res=16, hidden=32, T=4, B=2, epochs=2, minibatches=2, depth_dtype="float32")
    assert 16 * 16 * 4 < s["chunk_bytes_per_step"] < 16 * 16 * 4 + 600  # float32 depth dominates a step
    u8 = wire_sizes(res=16, hidden=32, T=4, B=2, epochs=2, minibatches=2)  # the default: uint8 depth
    assert s["chunk_bytes_per_step"] - u8["chunk_bytes_per_step"] == pytest.approx(16 * 16 * 3, abs=64)
    assert s["weights_bytes"] >= s["grad_bytes"] > 0 and s["grad_steps"] == 4


def test_paper_wire_sizes_and_a_measured_update_rate(tmp_path):
    """--policy-preset paper sizes the paper net's weights (12.45 M parameters, ~50 MB) and its 2-layer LSTM state;
    --gpu-json turns bench/gpu.py's measured samples/s (at its epochs) into the update's seconds per sample."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from bench.scale import gpu_update_cost

    p = wire_sizes(res=256, hidden=0, T=2, B=1, epochs=2, minibatches=2, preset="paper")
    assert 49e6 < p["weights_bytes"] < 51e6 and p["grad_bytes"] == pytest.approx(4 * 12.45e6, rel=0.01)
    g = tmp_path / "gpu.json"
    g.write_text(json.dumps({"device": "cuda:0", "device_name": "Some Card", "models": {
        "bench": {"samples_per_s": 20000.0, "epochs": 4}}}))
    t, where = gpu_update_cost(g, "bench", epochs=2)
    assert t == pytest.approx(2 / (20000.0 * 4)) and "Some Card" in where
    root = Path(__file__).resolve().parents[2]
    run = lambda *a: subprocess.run([sys.executable, str(root / "bench" / "scale.py"), "--res", "16",  # noqa: E731
                                     "--hidden", "32", "--T", "4", "--envs", "2", *a], capture_output=True, text=True)
    out = json.loads(run("--gpu-json", str(g)).stdout)
    assert out["learner_update"].startswith("bench/gpu.py on Some Card") and out["costs"]["t_train"] == pytest.approx(t, rel=1e-9)
    bad = run("--gpu-json", str(tmp_path / "missing.json"))
    assert bad.returncode != 0 and len(bad.stderr.strip().splitlines()) == 1 and "bench/gpu.py" in bad.stderr
    assert "ASSUMED" in json.loads(run("--gpu-speedup", "30").stdout)["learner_update"]
