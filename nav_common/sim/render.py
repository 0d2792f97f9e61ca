"""Egocentric depth (and RGB) by Embree ray casting, all envs of a process in one call.

Several scenes share one Embree scene: scene k is shifted by k * spacing along X, farther apart
than the depth range, so a batch whose envs sit in different scenes still costs a single call.
Depth is habitat's: planar (z-buffer) depth from a pinhole camera 1.25 m above the agent's floor,
clipped to [min_depth, max_depth] and scaled to [0, 1]. A ray that hits nothing reads 0 by default, as in
habitat-sim (its depth unprojection turns far-plane pixels into 0 m on purpose, gfx_batch/DepthUnprojection.cpp,
which habitat-lab then clips to min_depth); `depth_miss="max"` reads them as max_depth instead. Without RGB
only distances are asked of Embree (its DISTANCE query), which skips the hit records.
"""
from __future__ import annotations


import numpy as np
import trimesh
from embreex import rtcore_scene as rtcs
from embreex.mesh_construction import TriangleMesh

from nav_common.sim.kernels import depth_postprocess, fill_rays
from nav_common.sim.settings import CameraSpec  # noqa: F401  (its home before; the env and tests import it here)


_MISS = 1e36  # Embree leaves tfar at its initial 1e37 for a ray that hits nothing
_MISS32 = np.float32(_MISS)  # what numpy compared float32 tfar against (NEP 50)


class Renderer:
    def __init__(self, camera: CameraSpec, meshes: list[trimesh.Trimesh], max_batch: int):
        if camera.depth_miss not in ("zero", "max"):
            raise ValueError(f"camera.depth_miss must be 'zero' or 'max', got {camera.depth_miss!r}")
        self.camera = camera
        self.max_batch = max_batch
        self.cam_dirs = camera.ray_directions().astype(np.float32)
        extent = max(float(np.ptp(m.bounds[:, 0])) for m in meshes) if meshes else 0.0
        self.spacing = extent + 4 * camera.max_depth + 10.0
        self.offsets = np.zeros((len(meshes), 3), np.float32)
        self.offsets[:, 0] = np.arange(len(meshes)) * self.spacing
        tris, colors = [], []
        for k, m in enumerate(meshes):
            tris.append(m.triangles.astype(np.float32) + self.offsets[k])
            fc = getattr(m.visual, "face_colors", None)
            colors.append(np.asarray(fc)[:, :3] if fc is not None and len(fc) == len(m.faces)
                          else np.full((len(m.faces), 3), 160, np.uint8))
        self.face_colors = np.concatenate(colors + [np.zeros((1, 3), np.uint8)]).astype(np.uint8)  # last = miss
        self._scene = rtcs.EmbreeScene()
        TriangleMesh(self._scene, np.concatenate(tris))
        n = max_batch * len(self.cam_dirs)
        self._origins = np.empty((n, 3), np.float32)
        self._dirs = np.empty((n, 3), np.float32)
        # Row b of the ray buffers holds the rays of eye _eye[b] and yaw _yaw[b]: a step refills only the rows
        # whose agent moved or turned (NaN: never filled).
        self._eye = np.full((max_batch, 3), np.nan, np.float32)
        self._yaw = np.full(max_batch, np.nan)

    def cast(self, origins: np.ndarray, dirs: np.ndarray):
        """The raw Embree query render() makes for these rays: full hit records with RGB, distances only
        without (the benchmark's baseline is this same call)."""
        if self.camera.rgb:
            return self._scene.run(origins, dirs, output=1)
        return self._scene.run(origins, dirs, query="DISTANCE")

    def render(self, slots: np.ndarray, positions: np.ndarray, yaws: np.ndarray,
               depth_out: np.ndarray, rgb_out: np.ndarray | None = None, sincos=None) -> None:
        """Fill depth_out [B, H, W, 1] float32 (and rgb_out [B, H, W, 3] uint8) for B agents.
        `sincos`: (np.sin(yaws), np.cos(yaws)) when the caller has them."""
        cam = self.camera
        b = len(slots)
        hw = len(self.cam_dirs)
        n = b * hw
        yaws = np.asarray(yaws, np.float64)
        eye = np.asarray(positions, np.float32) + self.offsets[slots]
        eye[:, 1] += cam.sensor_height
        s, c = (np.sin(yaws), np.cos(yaws)) if sincos is None else sincos
        fill_rays(self._origins[:n].reshape(b, hw, 3), self._dirs[:n].reshape(b, hw, 3), self.cam_dirs, eye, yaws,
                  s, c, self._eye, self._yaw)
        res = self.cast(self._origins[:n], self._dirs[:n])
        tfar = (res["tfar"] if cam.rgb else res).reshape(b, hw)
        # clip to [min_depth, max_depth], a miss reads 0 m clipped to min_depth as habitat-lab does (or max_depth),
        # scaled to [0, 1]: one compiled pass (the numpy ufunc chain it replaced is in tests/sim/test_kernels.py)
        depth_postprocess(tfar, depth_out.reshape(b, hw), cam.min_depth, cam.max_depth, cam.depth_miss == "zero",
                          _MISS32)
        if rgb_out is not None:
            if not cam.rgb:
                raise ValueError("render() got an rgb buffer but the camera has rgb=False")
            prim = res["primID"]
            prim = np.where(prim < 0, len(self.face_colors) - 1, prim)
            rgb_out.reshape(n, 3)[:] = self.face_colors[prim]
