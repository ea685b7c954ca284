"""The Tello camera model, one copy for the objectives (JAX), the simulator's
ground truth (numpy) and the MuJoCo world (MJCF).

The camera is fixed and level: it sits ``offset`` (m) ahead of the drone
centre along the body x axis and looks along it, rotated by the drone's yaw.
Pinhole intrinsics: ``width`` x ``height`` px, focal lengths ``fx``, ``fy``
(px), principal point at the image centre. The defaults (1280 x 720,
fx = fy = 1000 px) give a field of view of about 65 x 40 degrees.

The functions take the drone state ``x = [x, y, z, yaw]`` and work on numpy
and JAX arrays alike (JAX in, JAX out).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np


def _xp(*arrays):
    """jax.numpy if any argument is a JAX array (or tracer), else numpy."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


@dataclasses.dataclass(frozen=True)
class Camera:
    """Pinhole camera on the drone. ``width``, ``height`` (px) are static (they
    set image shapes); ``fx``, ``fy`` (px) and ``offset`` (m) are PyTree leaves."""

    width: int = dataclasses.field(default=1280, metadata={"static": True})
    height: int = dataclasses.field(default=720, metadata={"static": True})
    fx: float = 1000.0
    fy: float = 1000.0
    offset: float = 0.05

    def half_fov(self):
        """Half fields of view (rad): (horizontal, vertical). Python floats for
        Python-float focal lengths (weakly typed under JAX, so float32 stays float32)."""
        if _xp(self.fx, self.fy) is jnp:
            return jnp.arctan(self.width / 2 / self.fx), jnp.arctan(self.height / 2 / self.fy)
        return math.atan(self.width / 2 / float(self.fx)), math.atan(self.height / 2 / float(self.fy))

    def fovy_degrees(self, margin: float = 1.0) -> float:
        """Full vertical field of view (deg), as MJCF's ``<camera fovy>`` wants it; with
        ``margin``, that of an image ``margin`` times larger at the same focal length
        (its central part is this camera's image)."""
        return 2 * math.degrees(math.atan(margin * self.height / 2 / float(self.fy)))

    def scaled(self, width: int) -> Camera:
        """The same field of view at another resolution (focal lengths scaled)."""
        s = width / self.width
        return dataclasses.replace(self, width=width, height=round(self.height * s), fx=self.fx * s, fy=self.fy * s)

    def mjcf(self, name: str = "drone_cam", margin: float = 1.0) -> str:
        """The MJCF ``<camera>`` element of this camera (see `fovy_degrees` for ``margin``),
        for a body at the drone centre whose x axis is the drone's heading (MuJoCo
        cameras look along their -z; MuJoCo assumes square pixels, fx = fy)."""
        fovy = self.fovy_degrees(margin)
        return f'<camera name="{name}" pos="{float(self.offset)} 0 0" xyaxes="0 -1 0 0 0 1" fovy="{fovy}"/>'


jax.tree_util.register_dataclass(Camera)


def camera_position(x, offset):
    """Camera centre (3,) (m): ``offset`` ahead of the drone along its yawed body x axis."""
    xp = _xp(x)
    return x[:3] + offset * xp.stack([xp.cos(x[3]), xp.sin(x[3]), xp.zeros_like(x[3])])


def camera_direction(yaw):
    """Unit optical axis (3,) of the level camera for a yaw (rad)."""
    xp = _xp(yaw)
    return xp.stack([xp.cos(yaw), xp.sin(yaw), xp.zeros_like(yaw)])


def camera_coordinates(x, point, offset):
    """(forward, left, up) of a world point (m) relative to the camera at drone state ``x``."""
    xp = _xp(x, point)
    rel = point - camera_position(x, offset)
    c, s = xp.cos(x[3]), xp.sin(x[3])
    return c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]
