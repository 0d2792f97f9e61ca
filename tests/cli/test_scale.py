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
