"""The one schema of the per-step rollout fields (nav_common.agent.step_schema) drives storage, the wire and the
batch: the chunk format it yields is pinned here byte for byte, so a chunk of an older actor still decodes."""
import hashlib
from dataclasses import fields

import numpy as np
import pytest
import torch

from nav_common.agent.rollout import RolloutBatch, RolloutStorage
from nav_common.agent.step_schema import STEP_FIELDS, STEP_NAMES
from nav_common.transport.messages import chunk_specs, learner_expect, storage_arrays
from nav_common.transport.wire import DTYPES, decode, encode
from nav_learner.gather import assemble

T, B, A, OBS = 3, 2, 4, {"depth": ((2, 2, 1), "<f4"), "pointgoal_with_gps_compass": ((2,), "<f4")}
# The chunk format before the schema (and the bytes of a chunk built by golden_storage() with it): changing any
# of these is a wire format change - old actors' chunks would no longer decode.
WIRE_STEP_FIELDS = [("prev_actions", "<i8", (0, A), None), ("masks", "<f4", None, (0.0, 1.0)),
                    ("actions", "<i8", (0, A), None), ("log_probs", "<f4", None, (-1e4, 0.0)),
                    ("values", "<f4", None, (-1e6, 1e6)), ("rewards", "<f4", None, (-1e6, 1e6)),
                    ("dones", "|b1", None, None), ("truncated", "|b1", None, None),
                    ("truncation_values", "<f4", None, (-1e6, 1e6))]
GOLDEN_SHA256 = "553118bdac7e90cc676fa872afd4d4eec342e357be72451680e2ffa0aa4a7191"  # 1344 bytes


def golden_storage() -> RolloutStorage:
    rng = np.random.default_rng(7)
    st = RolloutStorage(T, B, {k: (s, np.dtype(d)) for k, (s, d) in OBS.items()}, (1, 3))
    st.start(rng.standard_normal((1, B, 3)).astype(np.float32))
    for t in range(T):
        f32 = np.float32
        st.insert({"depth": rng.random((B, 2, 2, 1), f32), "pointgoal_with_gps_compass": rng.random((B, 2), f32)},
                  rng.integers(0, A, B), (rng.random(B) > 0.3).astype(f32), rng.integers(0, A, B),
                  -rng.random(B).astype(f32), rng.standard_normal(B).astype(f32), rng.standard_normal(B).astype(f32),
                  rng.random(B) > 0.5, rng.random(B) > 0.7,
                  *([rng.standard_normal(B).astype(f32)] if t != 1 else []))  # step 1 leaves the optional one out
    return st


def golden_chunk() -> bytes:
    return encode("chunk", "r", "w0", 5, 9, storage_arrays(golden_storage(), np.arange(B, dtype=np.float32)),
                  {"steps": T})


def test_the_chunk_format_is_the_one_before_the_schema():
    specs = chunk_specs({"depth": OBS["depth"]}, (1, 3), A)
    assert list(specs) == ["obs/depth", *STEP_NAMES, "hidden", "bootstrap_value"]
    assert [(k, s.dtype, s.range, s.bound) for k, s in specs.items() if k in STEP_NAMES] == WIRE_STEP_FIELDS
    assert all(specs[k].shape == ("T", "B") and specs[k].finite for k in STEP_NAMES)
    buf = golden_chunk()
    assert hashlib.sha256(buf).hexdigest() == GOLDEN_SHA256, "the chunk bytes changed: a wire format change"
    assert all(f.dtype in DTYPES for f in STEP_FIELDS)


def test_storage_wire_and_batch_agree_field_by_field():
    st = golden_storage()
    assert (st.truncation_values[1] == 0).all()  # left out -> 0
    msg = decode(golden_chunk(), learner_expect("r", OBS, (1, 3), A, max_steps=T, max_envs=B, max_episode_len=50))
    mine, gathered = st.to_batch(torch.arange(B, dtype=torch.float32)), assemble([msg], T)
    assert {f.batch for f in STEP_FIELDS} <= {f.name for f in fields(RolloutBatch)}
    for f in STEP_FIELDS:
        ref = getattr(st, f.name)
        assert ref.shape == (T, B) and ref.dtype == np.dtype(f.dtype)
        np.testing.assert_array_equal(msg.arrays[f.name], ref)
        for batch in (mine, gathered):
            got = getattr(batch, f.batch)
            assert got.dtype == torch.from_numpy(ref).dtype
            np.testing.assert_array_equal(got.numpy(), ref)
    assert mine.old_log_probs.data_ptr() == st.log_probs.ctypes.data  # to_batch shares the storage's memory


def test_insert_takes_the_schema_order_and_names_it_when_miscalled():
    st = RolloutStorage(2, 1, {}, (1, 1))
    with pytest.raises(TypeError, match="prev_actions, masks"):
        st.insert({}, *[np.zeros(1)] * (len(STEP_FIELDS) - 2))
    st.insert({}, *[np.ones(1)] * (len(STEP_FIELDS) - 1), None)  # None for the optional one -> 0
    assert st.truncation_values[0, 0] == 0 and st.log_probs[0, 0] == 1 and st.step == 1
