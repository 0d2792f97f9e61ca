"""Wire format: bit-exact round trips and every malformed case rejected with its reason."""
import msgpack
import numpy as np
import pytest

from nav_common.agent.rollout import RolloutStorage
from nav_common.transport import keys
from nav_common.transport.messages import (actor_expect, learner_expect, obs_spec_of, storage_arrays,
                                           weights_arrays, weights_from_arrays)
from nav_common.transport.wire import (MAGIC, Rejections, WireError, _PREFIX, decode, encode)

T, B, L, H, A = 6, 3, 1, 16, 4
OBS = obs_spec_of((8, 8), rgb=True)


EPISODE = {"success": 1.0, "spl": 0.5, "soft_spl": 0.6, "distance_to_goal": 0.1, "path_length": 3.0, "collisions": 0,
           "steps": 12}


def filled_storage(seed=0) -> tuple[RolloutStorage, np.ndarray]:
    rng = np.random.default_rng(seed)
    spec = {k: (shape, np.dtype(dt)) for k, (shape, dt) in OBS.items()}
    st = RolloutStorage(T, B, spec, (L, H))
    st.start(rng.standard_normal((L, B, H)).astype(np.float32))
    for _ in range(T):
        st.insert({"depth": rng.random((B, 8, 8, 1), np.float32), "pointgoal_with_gps_compass": rng.standard_normal((B, 2)).astype(np.float32),
                   "rgb": rng.integers(0, 256, (B, 8, 8, 3), dtype=np.uint8)},
                  rng.integers(0, A, B), (rng.random(B) > 0.2).astype(np.float32), rng.integers(0, A, B),
                  -np.abs(rng.standard_normal(B)), rng.standard_normal(B), rng.standard_normal(B), rng.random(B) > 0.7,
                  rng.random(B) > 0.9, rng.standard_normal(B))
    return st, rng.standard_normal(B).astype(np.float32)


def expect(run="r1"):
    return learner_expect(run, OBS, (L, H), A, max_steps=T, max_envs=8, max_episode_len=500)


def chunk_bytes(run="r1", **override):
    st, bv = filled_storage()
    arrays = {**storage_arrays(st, bv), **override}
    return encode("chunk", run, "w0", 3, 7, arrays, {"steps": T, "episodes": [EPISODE], "returns": [1.5]}), st, bv


def test_chunk_round_trip_is_bit_exact_and_zero_copy():
    buf, st, bv = chunk_bytes()
    msg = decode(buf, expect())
    assert (msg.kind, msg.run, msg.sender, msg.version, msg.seq) == ("chunk", "r1", "w0", 3, 7)
    assert msg.meta == {"steps": T, "episodes": [EPISODE], "returns": [1.5]}
    for k in OBS:
        assert msg.arrays[f"obs/{k}"].tobytes() == st.obs[k].tobytes()
    for name, ref in (("actions", st.actions), ("log_probs", st.log_probs), ("dones", st.dones),
                      ("truncation_values", st.truncation_values), ("hidden", st.hidden), ("bootstrap_value", bv)):
        got = msg.arrays[name]
        assert got.dtype == ref.dtype and got.shape == ref.shape and got.tobytes() == ref.tobytes()
    a = msg.arrays["obs/depth"]
    assert not a.flags.writeable and np.shares_memory(a, np.frombuffer(buf, np.uint8))  # a view, not a copy


def test_preempted_prefix_round_trips():
    st, bv = filled_storage()
    st.step = 2  # what a preempted rollout leaves
    msg = decode(encode("chunk", "r1", "w0", 0, 0, storage_arrays(st, bv)), expect())
    assert msg.arrays["actions"].shape == (2, B) and np.array_equal(msg.arrays["actions"], st.actions[:2])


def test_weights_round_trip():
    import torch
    from nav_common.agent.policy import Policy, PolicyConfig

    torch.manual_seed(0)
    pol = Policy(PolicyConfig(depth=(40, 40), hidden=32))
    state = pol.state_dict()
    msg = decode(encode("weights", "r1", "learner", 5, 5, weights_arrays(state)), actor_expect("r1", state))
    w = weights_from_arrays(msg.arrays)
    assert set(w) == set(state) and all(np.array_equal(w[k], state[k].numpy()) for k in state)
    other = Policy(PolicyConfig(depth=(40, 40), hidden=16)).state_dict()  # a run with another width
    with pytest.raises(WireError) as e:
        decode(encode("weights", "r1", "learner", 5, 5, weights_arrays(other)), actor_expect("r1", state))
    assert e.value.reason == "shape"


def reason_of(buf, exp=None) -> str:
    with pytest.raises(WireError) as e:
        decode(buf, exp or expect())
    assert "\n" not in str(e.value)
    return e.value.reason


def with_header(buf: bytes, **changes) -> bytes:
    """Re-pack the header of a valid message with some fields changed, keeping the data section aligned."""
    _, hlen = _PREFIX.unpack_from(buf, 0)
    h = msgpack.unpackb(buf[8:8 + hlen])
    h.update(changes)
    old_start = 8 + hlen + (-(8 + hlen)) % 64
    new = msgpack.packb(h, use_bin_type=True)
    start = 8 + len(new)
    return _PREFIX.pack(MAGIC, len(new)) + new + b"\0" * ((-start) % 64) + buf[old_start:]


def test_malformed_messages_are_rejected_with_their_reason():
    good, st, bv = chunk_bytes()
    arrays = msgpack.unpackb(good[8:8 + _PREFIX.unpack_from(good, 0)[1]])["arrays"]
    assert reason_of(b"\x00" * 64) == "garbage"
    assert reason_of(good[: len(good) // 2]) == "truncated"
    assert reason_of(b"NA") == "truncated"
    assert reason_of(MAGIC + b"\x10\x00\x00\x00" + b"\xc1" * 16) == "header"  # 0xc1 is never valid msgpack
    assert reason_of(with_header(good, schema=99)) == "schema"
    assert reason_of(with_header(good, run="other")) == "run"
    assert reason_of(with_header(good, kind="weights")) == "kind"  # a valid kind the learner does not accept
    assert reason_of(with_header(good, kind="bogus")) == "kind"
    assert reason_of(with_header(good, version="3")) == "header"
    # Declared sizes far larger than the payload: rejected before any allocation.
    huge = [list(e) for e in arrays]
    huge[0][2], huge[0][4] = [10**6, 10**6, 10**3], 4 * 10**15
    assert reason_of(with_header(good, arrays=huge)) == "truncated"
    lie = [list(e) for e in arrays]
    lie[0][4] += 4  # nbytes disagreeing with shape x itemsize
    assert reason_of(with_header(good, arrays=lie)) == "size"
    obj = [list(e) for e in arrays]
    obj[0][1] = "|O"
    assert reason_of(with_header(good, arrays=obj)) == "dtype"
    assert reason_of(MAGIC + b"\xff\xff\xff\xff") == "size"  # a 4 GB header length
    # Valid layout, wrong content for this run.
    assert reason_of(encode("chunk", "r1", "w0", 0, 0,
                            {**storage_arrays(st, bv), "obs/depth": st.obs["depth"].astype(np.float64)})) == "dtype"
    assert reason_of(encode("chunk", "r1", "w0", 0, 0,
                            {**storage_arrays(st, bv), "obs/depth": np.zeros((T, B, 9, 8, 1), np.float32)})) == "shape"
    assert reason_of(encode("chunk", "r1", "w0", 0, 0,
                            {**storage_arrays(st, bv), "bootstrap_value": np.zeros(B + 1, np.float32)})) == "shape"
    st_long = RolloutStorage(T + 1, B, {k: (s, np.dtype(d)) for k, (s, d) in OBS.items()}, (L, H))
    st_long.step = T + 1  # more steps than the run's T
    assert reason_of(encode("chunk", "r1", "w0", 0, 0, storage_arrays(st_long, bv))) == "shape"
    missing = storage_arrays(st, bv)
    del missing["rewards"]
    assert reason_of(encode("chunk", "r1", "w0", 0, 0, missing)) == "arrays"
    for bad in (np.nan, np.inf):
        r = st.rewards.copy()
        r[1, 2] = bad
        assert reason_of(encode("chunk", "r1", "w0", 0, 0, {**storage_arrays(st, bv), "rewards": r})) == "nonfinite"
    for bad in (-1, A):
        a = st.actions.copy()
        a[0, 0] = bad
        assert reason_of(encode("chunk", "r1", "w0", 0, 0, {**storage_arrays(st, bv), "actions": a})) == "range"


def test_rejections_are_counted_and_good_messages_pass():
    good, _, _ = chunk_bytes()
    rej = Rejections()
    assert rej.decode_or_count(b"junk" * 10, expect()) is None
    assert rej.decode_or_count(with_header(good, run="x"), expect()) is None
    assert rej.decode_or_count(good, expect()) is not None
    assert dict(rej) == {"garbage": 1, "run": 1}


def test_control_messages_carry_no_arrays():
    ok = decode(encode("control", "r1", "learner", 4, 1, meta={"cmd": "preempt", "min_steps": 2}), actor_expect("r1"))
    assert ok.meta["cmd"] == "preempt" and ok.arrays == {}
    with pytest.raises(WireError) as e:
        decode(encode("control", "r1", "learner", 4, 1, {"x": np.zeros(3, np.float32)}), actor_expect("r1"))
    assert e.value.reason == "arrays"
    with pytest.raises(ValueError, match="dtype"):
        encode("chunk", "r1", "w0", 0, 0, {"x": np.array([object()])})


def test_keys():
    assert keys.chunk("run1", "w-3") == "nav/run1/chunk/w-3"
    assert keys.worker_of_chunk(keys.chunk("run1", "w-3")) == "w-3"
    assert keys.parse_alive(keys.alive("run1", "actor", "w0")) == ("run1", "actor", "w0")
    for bad in ("a/b", "*", "x$", "", "a b"):
        with pytest.raises(ValueError, match="key chunk"):
            keys.chunk(bad, "w0")
    with pytest.raises(ValueError, match="role"):
        keys.alive("r", "king", "x")
