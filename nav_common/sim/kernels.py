"""Compiled (numba) kernels for the env's per-step hot path: the batched try_step, the ray buffers and
the depth postprocess.

At 16 envs and 32x32 depth a step's Embree call takes ~2 ms; the same work as numpy array code costs ~50
numpy calls of 1-3 us each (motion.py), which is what kept the env below 0.8 of raw Embree. These kernels
do it in one call each.

try_step_many is NavGrid.try_step transcribed per agent (same samples, same float expressions in the same
order, float32 where the scalar code computes in float32), so it returns the same positions bit for bit as
NavGrid.try_step and motion.try_step_counted (tests/sim/test_kernels.py checks both on thousands of moves).
numba compiles without fastmath: no reassociation, no FMA contraction, so IEEE results match CPython's.
The one expression not shared with CPython is math.hypot for the wall-tangent candidate's sample count
(libm's hypot vs CPython's own): they can differ in the last bit, which changes a count only if
|v| / (cell / 4) lands on an integer to within one ulp.

`cache=True`: the compiled code is written next to this file (or numba's cache dir when that is read-only),
so only the first process on a machine compiles (~5 s for all kernels on a loaded box); a spawned worker loads
it on its first step (~0.6 s of LLVM start-up at load 13, once per process).
"""
from __future__ import annotations

import math

import numba
import numpy as np

_JIT = dict(cache=True, nogil=True)


@numba.njit(**_JIT)
def _nav(nav, x0, z0, cell, x, z):
    """NavGrid._nav_xz: the cell by division, as the scalar code finds it."""
    i = math.floor((z - z0) / cell)
    j = math.floor((x - x0) / cell)
    return 0 <= i < nav.shape[0] and 0 <= j < nav.shape[1] and nav[i, j]


@numba.njit(**_JIT)
def _free(nav, x0, z0, cell, px, pz, dx, dz, n):
    """NavGrid.free_fraction with its sample count n."""
    inv = 1.0 / cell
    rows, cols = nav.shape
    prev = 0.0
    for k in range(n):
        t = k / (n - 1)
        i = math.floor((pz + t * dz - z0) * inv)
        j = math.floor((px + t * dx - x0) * inv)
        if not (0 <= i < rows and 0 <= j < cols and nav[i, j]):
            return prev
        prev = t
    return 1.0


@numba.njit(**_JIT)
def _count(length, quarter):
    """free_fraction's sample count for a segment of this length."""
    return max(2, math.ceil(length / quarter) + 1)


@numba.njit(**_JIT)
def try_step_many(nav, normals, x0, z0, cell, p, d, n, sliding, out):
    """NavGrid.try_step for rows of p (k, 2) float64 by d (k, 2) float64 with sample counts n (k,) int64,
    into out (k, 2). nav: the grid's navigable (rows, cols) bool; normals: NavGrid.wall_normal at every cell
    centre (rows * cols, 2) float32 (motion._normal_table)."""
    rows, cols = nav.shape
    quarter = 0.25 * cell
    for r in range(p.shape[0]):
        px, pz, dx, dz = p[r, 0], p[r, 1], d[r, 0], d[r, 1]
        t = _free(nav, x0, z0, cell, px, pz, dx, dz, n[r])
        ex, ez = px + dx, pz + dz
        if t >= 1.0:
            out[r, 0], out[r, 1] = ex, ez
            continue
        cx, cz = px + t * dx, pz + t * dz
        if not _nav(nav, x0, z0, cell, cx, cz):  # rounding put the contact point across a cell edge
            cx, cz = px, pz
        if not sliding:
            out[r, 0], out[r, 1] = cx, cz
            continue
        rx, rz = ex - cx, ez - cz
        # wall_normal(c): the nearest cell centre (round half to even, as Python's round), float32
        fi = np.rint((cz - z0) / cell - 0.5)
        fj = np.rint((cx - x0) / cell - 0.5)
        i = int(min(max(fi, 0.0), rows - 1.0))
        j = int(min(max(fj, 0.0), cols - 1.0))
        n0, n1 = normals[i * cols + j, 0], normals[i * cols + j, 1]
        into = rx * np.float64(n0) + rz * np.float64(n1)
        bx, bz, best_gain = cx, cz, 1e-9
        for c in range(3):
            if c == 0:
                vx, vz, m = rx, 0.0, _count(abs(rx), quarter)
            elif c == 1:
                vx, vz, m = 0.0, rz, _count(abs(rz), quarter)
            else:
                if not into < 0:
                    break
                i32 = np.float32(into)  # the scalar `rem - into * n`: a Python float times float32 is float32
                vx = rx - np.float64(i32 * n0)
                vz = rz - np.float64(i32 * n1)
                m = _count(math.hypot(vx, vz), quarter)
            f = _free(nav, x0, z0, cell, cx, cz, vx, vz, m)
            qx, qz = cx + f * vx, cz + f * vz
            gain = (qx - cx) * dx + (qz - cz) * dz
            if gain > best_gain and _nav(nav, x0, z0, cell, qx, qz):
                bx, bz, best_gain = qx, qz, gain
        out[r, 0], out[r, 1] = bx, bz


@numba.njit(**_JIT)
def depth_postprocess(tfar, depth, min_depth, max_depth, miss_zero, miss):
    """tfar, depth: (B, H * W) float32. One pass of Renderer.render's depth: clip tfar to [min_depth, max_depth], a miss (tfar > miss) reads
    min_depth when miss_zero, then (d - min_depth) / (max_depth - min_depth), all in float32 as numpy does it."""
    lo, hi = np.float32(min_depth), np.float32(max_depth)
    scale = np.float32(1.0 / (max_depth - min_depth))
    for r in range(tfar.shape[0]):  # 2-D indexing: depth may be any view, it is written in place
        for k in range(tfar.shape[1]):
            v = tfar[r, k]
            x = max(lo, min(v, hi))
            if miss_zero and v > miss:
                x = lo
            if min_depth:
                x = x - lo
            depth[r, k] = x * scale


@numba.njit(**_JIT)
def fill_rays(origins, dirs, cam_dirs, eye, yaws, sin, cos, last_eye, last_yaw):
    """Renderer.render's ray buffers: row b of origins / dirs (B, H * W, 3) float32 holds the rays of an eye at
    eye[b] (float32) looking along yaw yaws[b]; only rows whose eye or yaw changed since last_eye / last_yaw
    (NaN: never filled; updated here) are rewritten. World direction = camera direction (x right, y up,
    z forward) through the heading's right (cos, 0, -sin) and forward (-sin, 0, -cos) (habitat's convention:
    yaw about +Y, yaw 0 looks along -Z, +X to the right), in float32."""
    hw = cam_dirs.shape[0]
    for b in range(eye.shape[0]):
        ex, ey, ez = eye[b, 0], eye[b, 1], eye[b, 2]
        if not (ex == last_eye[b, 0] and ey == last_eye[b, 1] and ez == last_eye[b, 2]):
            for k in range(hw):
                origins[b, k, 0], origins[b, k, 1], origins[b, k, 2] = ex, ey, ez
            last_eye[b, 0], last_eye[b, 1], last_eye[b, 2] = ex, ey, ez
        if yaws[b] != last_yaw[b]:
            s, c = np.float32(sin[b]), np.float32(cos[b])
            for k in range(hw):
                x, y, z = cam_dirs[k, 0], cam_dirs[k, 1], cam_dirs[k, 2]
                dirs[b, k, 0] = x * c - z * s
                dirs[b, k, 1] = y
                dirs[b, k, 2] = -(x * s) - z * c
            last_yaw[b] = yaws[b]
