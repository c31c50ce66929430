"""Headless OpenGL for MuJoCo: EGL on a GPU machine, OSMesa on CPU, chosen before MuJoCo loads.

MuJoCo reads ``MUJOCO_GL`` when it is imported, so this module must be imported first (the
``aquajepa.sim`` package does). A value already set by the user wins.
"""

from __future__ import annotations

import atexit
import ctypes.util
import os

import numpy as np

MISSING_GL_HELP = ("headless rendering needs OSMesa on CPU (Debian package libosmesa6: "
                   "`apt-get install libosmesa6`) or EGL on a GPU (libegl1 and the GPU driver)")


def choose_backend() -> str | None:
    """Set and return ``MUJOCO_GL``: egl with a GPU and libEGL, else osmesa, else egl, else None."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    has_gpu = os.path.exists("/dev/nvidia0")
    egl, osmesa = ctypes.util.find_library("EGL"), ctypes.util.find_library("OSMesa")
    choice = "egl" if has_gpu and egl else "osmesa" if osmesa else "egl" if egl else None
    if choice:
        os.environ["MUJOCO_GL"] = choice
    return choice


BACKEND = choose_backend()

import mujoco  # noqa: E402  (after MUJOCO_GL is set)

_contexts: dict[tuple[int, int], object] = {}


@atexit.register
def _free_contexts() -> None:
    for ctx in _contexts.values():
        ctx.free()
    _contexts.clear()


def _context(width: int, height: int):
    key = (width, height)
    if key not in _contexts:
        if BACKEND is None:
            raise RuntimeError(f"No OpenGL backend found: {MISSING_GL_HELP}")
        try:
            ctx = mujoco.GLContext(width, height)
        except Exception as exc:  # the backend library is missing or broken
            raise RuntimeError(f"MUJOCO_GL={BACKEND} failed to start ({exc}): {MISSING_GL_HELP}") from exc
        _contexts[key] = ctx
    ctx = _contexts[key]
    ctx.make_current()
    return ctx


class OffscreenRenderer:
    """RGB and linear depth from one render pass of a fixed camera (no anti-aliasing).

    ``hide_group`` is a geom group left out of the image (the vehicle's own hull).
    """

    def __init__(self, model: mujoco.MjModel, height: int, width: int, camera: str, hide_group: int | None = None):
        self.model, self.height, self.width = model, height, width
        _context(width, height)
        self._scene = mujoco.MjvScene(model, maxgeom=200)
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        self._opt = mujoco.MjvOption()
        if hide_group is not None:
            self._opt.geomgroup[hide_group] = 0
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        self._pert = mujoco.MjvPerturb()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._depth = np.empty((height, width), dtype=np.float32)
        extent = model.stat.extent
        self._near, self._far = model.vis.map.znear * extent, model.vis.map.zfar * extent

    def render(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 (H, W, 3) and depth along the camera axis float32 (H, W) in m."""
        _context(self.width, self.height)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        mujoco.mjv_updateScene(self.model, data, self._opt, self._pert, self._cam,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._rect, self._con)
        rgb = self._rgb[::-1].copy()
        z = self._depth[::-1]
        depth = self._near / (1.0 - z * (1.0 - self._near / self._far))
        return rgb, depth.astype(np.float32)

    def close(self) -> None:
        self._con.free()

