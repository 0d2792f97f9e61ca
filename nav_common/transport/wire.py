"""Messages on the wire: a msgpack header plus raw array buffers, decoded as zero-copy numpy views. No pickle.

Layout of one message (all integers little-endian):

    b"NAVW" | u32 header length | msgpack header | zero padding to 64 | array buffers, each 64-byte aligned

    header = {"schema": 1, "run": str, "sender": str, "version": int (policy version), "seq": int,
              "kind": one of KINDS, "meta": {small msgpack-able values},
              "arrays": [[name, dtype ("<f4", "|u1", ...), shape, offset from the data start, nbytes], ...]}

Decoding is two steps. `decode_raw` checks the layout alone: magic, header length, msgpack, header types,
declared dtypes (a whitelist: no object arrays), shapes and sizes against the bytes actually present - a
header declaring a 10^15-element array over a 100-byte payload is rejected before anything is allocated.
`decode(buf, expect)` adds the checks against the run's config: schema, run id, kind, the exact set of array
names, their dtypes and shapes (named dims like "T" must agree across arrays and lie within bounds), finite
floats and integer ranges (actions in [0, num_actions)). Every failure is a WireError whose `reason` is one
of REASONS, so a receiver can count rejections by reason and keep going.
"""
from __future__ import annotations

import math
import struct
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable

import msgpack
import numpy as np

MAGIC = b"NAVW"
SCHEMA = 1
ALIGN = 64
MAX_HEADER = 32 << 20  # the run spec (configs + training episodes) is the largest header
MAX_NDIM = 8
KINDS = ("chunk", "trajectory", "weights", "spec", "control", "checkpoint", "metrics")
DTYPES = ("<f4", "<f2", "<f8", "<i8", "<i4", "<i2", "|i1", "|u1", "|b1")
REASONS = ("garbage", "truncated", "header", "schema", "run", "kind", "arrays", "dtype", "shape", "size",
           "nonfinite", "range", "meta")
_PREFIX = struct.Struct("<4sI")


class WireError(ValueError):
    """A message that must be dropped; `reason` (one of REASONS) is what a receiver counts."""

    def __init__(self, reason: str, detail: str):
        assert reason in REASONS, reason
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass
class Message:
    kind: str
    run: str
    sender: str
    version: int
    seq: int
    meta: dict
    arrays: dict[str, np.ndarray] = field(repr=False)  # read-only views into the received buffer
    nbytes: int = 0


def _pad(n: int) -> int:
    return (-n) % ALIGN


def encode(kind: str, run: str, sender: str, version: int, seq: int, arrays: dict[str, np.ndarray] | None = None,
           meta: dict | None = None) -> bytes:
    """One message as bytes (what zenoh's put takes). Arrays are copied once, into the output buffer."""
    if kind not in KINDS:
        raise ValueError(f"unknown message kind {kind!r} (one of {', '.join(KINDS)})")
    table, offset, items = [], 0, []
    for name, a in (arrays or {}).items():
        a = np.asarray(a)
        dt = a.dtype.newbyteorder("<") if a.dtype.byteorder == ">" else a.dtype
        if dt.str not in DTYPES:
            raise ValueError(f"array {name!r}: dtype {a.dtype} cannot go on the wire (allowed: {', '.join(DTYPES)})")
        a = np.ascontiguousarray(a, dtype=dt)
        table.append([name, dt.str, list(a.shape), offset, a.nbytes])
        items.append((offset, a))
        offset += a.nbytes + _pad(a.nbytes)
    header = msgpack.packb({"schema": SCHEMA, "run": run, "sender": sender, "version": int(version),
                            "seq": int(seq), "kind": kind, "meta": meta or {}, "arrays": table},
                           use_bin_type=True)
    start = _PREFIX.size + len(header)
    start += _pad(start)
    out = bytearray(start + offset)
    _PREFIX.pack_into(out, 0, MAGIC, len(header))
    out[_PREFIX.size:_PREFIX.size + len(header)] = header
    view = memoryview(out)
    for off, a in items:
        view[start + off:start + off + a.nbytes] = a.reshape(-1).view(np.uint8)
    return bytes(out)


def _header(buf) -> tuple[dict, int]:
    n = len(buf)
    if n < _PREFIX.size:
        raise WireError("truncated", f"{n} bytes, shorter than the {_PREFIX.size}-byte prefix")
    magic, hlen = _PREFIX.unpack_from(buf, 0)
    if magic != MAGIC:
        raise WireError("garbage", f"bad magic {bytes(magic)!r} (not a navfleet message)")
    if hlen > MAX_HEADER:
        raise WireError("size", f"declared header of {hlen} bytes exceeds {MAX_HEADER}")
    if _PREFIX.size + hlen > n:
        raise WireError("truncated", f"header needs {hlen} bytes, {n - _PREFIX.size} present")
    try:
        header = msgpack.unpackb(bytes(buf[_PREFIX.size:_PREFIX.size + hlen]), raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises several types for malformed input
        raise WireError("header", f"undecodable msgpack header ({type(e).__name__})") from None
    if not isinstance(header, dict):
        raise WireError("header", "header is not a map")
    start = _PREFIX.size + hlen
    return header, start + _pad(start)


def _field(h: dict, name: str, tp):
    v = h.get(name)
    if not isinstance(v, tp) or (tp is int and isinstance(v, bool)):
        raise WireError("header", f"header field {name!r} missing or not {getattr(tp, '__name__', tp)}")
    return v


def decode_raw(buf) -> Message:
    """Layout checks only (see the module doc); arrays are zero-copy read-only views of `buf`."""
    header, data_start = _header(buf)
    schema = header.get("schema")
    if schema != SCHEMA:
        raise WireError("schema", f"schema version {schema!r}, this build reads {SCHEMA}")
    kind, run = _field(header, "kind", str), _field(header, "run", str)
    sender, version, seq = _field(header, "sender", str), _field(header, "version", int), _field(header, "seq", int)
    meta, table = _field(header, "meta", dict), _field(header, "arrays", list)
    if kind not in KINDS:
        raise WireError("kind", f"unknown kind {kind!r}")
    n, end_prev, arrays = len(buf), 0, {}
    for entry in table:
        if not (isinstance(entry, list) and len(entry) == 5 and isinstance(entry[0], str)):
            raise WireError("header", "array entry is not [name, dtype, shape, offset, nbytes]")
        name, dt, shape, off, nbytes = entry
        if name in arrays:
            raise WireError("arrays", f"array {name!r} declared twice")
        if dt not in DTYPES:
            raise WireError("dtype", f"array {name!r}: dtype {dt!r} not allowed")
        if not (isinstance(shape, list) and len(shape) <= MAX_NDIM
                and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)):
            raise WireError("shape", f"array {name!r}: shape {str(shape)[:60]} is not a list of <= {MAX_NDIM} "
                                     "non-negative ints")
        if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in (off, nbytes)):
            raise WireError("header", f"array {name!r}: offset/nbytes must be non-negative ints")
        itemsize = np.dtype(dt).itemsize
        count = math.prod(shape)  # Python ints: no overflow on absurd shapes
        if count * itemsize != nbytes:
            raise WireError("size", f"array {name!r}: shape {shape} x {itemsize} B != declared {nbytes} B")
        if off < end_prev or off % ALIGN:
            raise WireError("header", f"array {name!r}: offset {off} overlaps or is misaligned")
        if data_start + off + nbytes > n:
            raise WireError("truncated", f"array {name!r} needs bytes up to {data_start + off + nbytes}, "
                                         f"message has {n}")
        a = np.frombuffer(buf, dtype=np.dtype(dt), count=count, offset=data_start + off).reshape(shape)
        arrays[name] = a
        end_prev = off + nbytes + _pad(nbytes)
    if data_start + end_prev < n and n - (data_start + end_prev) >= ALIGN:
        raise WireError("size", f"{n - data_start - end_prev} trailing bytes after the last array")
    return Message(kind, run, sender, version, seq, meta, arrays, n)


# ---- validation against the run's config -------------------------------------------------------------------------
@dataclass(frozen=True)
class ArraySpec:
    dtype: str  # one of DTYPES
    shape: tuple  # ints, or names ("T", "B") bound consistently across the message's arrays
    finite: bool = True  # floats only: reject NaN / inf
    range: tuple[int, int] | None = None  # integers: lo <= x < hi
    bound: tuple[float, float] | None = None  # floats: lo <= x <= hi (finite but absurd values overflow PPO)


@dataclass
class Expect:
    """What a receiver accepts: the run id, and per kind the exact array set (None = no arrays). `bounds`
    limits every named dim: {"T": (1, 128), "B": (1, 64)}; `meta` checks a kind's meta dict (types and ranges of
    what the receiver reads from it), so a hostile meta cannot crash the receiver later."""
    run: str
    kinds: dict[str, dict[str, ArraySpec] | None]
    bounds: dict[str, tuple[int, int]] = field(default_factory=dict)
    meta: dict[str, Callable[[Message], None]] = field(default_factory=dict)  # per kind: raise WireError("meta")


def check(msg: Message, expect: Expect) -> dict[str, int]:
    """Raise WireError unless `msg` fits `expect`; returns the bound named dims."""
    if msg.run != expect.run:
        raise WireError("run", f"run {msg.run!r}, expected {expect.run!r}")
    if msg.kind not in expect.kinds:
        raise WireError("kind", f"kind {msg.kind!r} not accepted here (accepts {', '.join(expect.kinds)})")
    specs = expect.kinds[msg.kind] or {}
    if set(specs) != set(msg.arrays):
        missing, extra = sorted(set(specs) - set(msg.arrays)), sorted(set(msg.arrays) - set(specs))
        raise WireError("arrays", f"{msg.kind}: missing {missing[:3]} unexpected {extra[:3]}")
    dims: dict[str, int] = {}
    for name, spec in specs.items():
        a = msg.arrays[name]
        if a.dtype.str != spec.dtype:
            raise WireError("dtype", f"{name}: dtype {a.dtype.str}, expected {spec.dtype}")
        if a.ndim != len(spec.shape):
            raise WireError("shape", f"{name}: shape {a.shape}, expected {spec.shape}")
        for got, want in zip(a.shape, spec.shape):
            if isinstance(want, str):
                if dims.setdefault(want, got) != got:
                    raise WireError("shape", f"{name}: dim {want}={got} disagrees with {dims[want]}")
            elif got != want:
                raise WireError("shape", f"{name}: shape {a.shape}, expected {spec.shape}")
    for d, v in dims.items():
        lo, hi = expect.bounds.get(d, (0, 1 << 62))
        if not lo <= v <= hi:
            raise WireError("shape", f"dim {d}={v} outside [{lo}, {hi}]")
    for name, spec in specs.items():
        a = msg.arrays[name]
        if a.size == 0:
            continue
        if spec.finite and a.dtype.kind == "f" and not np.isfinite(a).all():
            raise WireError("nonfinite", f"{name} holds NaN or inf")
        if spec.range is not None and (a.min() < spec.range[0] or a.max() >= spec.range[1]):
            raise WireError("range", f"{name} outside [{spec.range[0]}, {spec.range[1]})")
        if spec.bound is not None and (a.min() < spec.bound[0] or a.max() > spec.bound[1]):
            raise WireError("range", f"{name} outside [{spec.bound[0]:g}, {spec.bound[1]:g}]")
    if msg.kind in expect.meta:
        try:
            expect.meta[msg.kind](msg)
        except WireError:
            raise
        except (TypeError, KeyError, AttributeError, ValueError, OverflowError) as e:  # a check's own slip
            raise WireError("meta", f"{msg.kind} meta unreadable ({type(e).__name__})") from None
    return dims


def decode(buf, expect: Expect) -> Message:
    msg = decode_raw(buf)
    check(msg, expect)
    return msg


class Rejections(Counter):
    """Counts dropped messages by reason; `decode_or_count` is the receiving side's one call."""

    def decode_or_count(self, buf, expect: Expect) -> Message | None:
        try:
            return decode(buf, expect)
        except WireError as e:
            self[e.reason] += 1
            self.last = str(e)
            return None
