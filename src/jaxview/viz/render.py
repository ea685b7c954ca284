"""RGB renders for the operator's views in simulation: the drone camera and, if the arm model
has one, the end-effector camera, from a `jaxview.sim.world.GroundTruthWorld` state.

`CameraRenderer` keeps its own copy of the world's MuJoCo model and data (the judge edits
the model's colours while it renders), and opens its OSMesa/EGL context on the first
`render`, so it can live in the logging thread. Close it in the thread that rendered.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import mujoco
import numpy as np

from jaxview.camera import Camera
from jaxview.sim.world import DRONE_GROUP, view_option  # the drone's own box: hidden from its camera

DRONE_CAMERA = "drone_cam"  # the MJCF camera of `jaxview.sim.world` (the design Camera)
DRONE_BODY = "drone"


@dataclasses.dataclass(frozen=True)
class Frame:
    """One render: the image (H, W, 3) uint8 RGB and the camera's world pose (m, rotation matrix whose
    columns are the MuJoCo camera's x right, y up, -z viewing axes)."""

    image: np.ndarray
    position: np.ndarray
    rotation: np.ndarray


def arm_cameras(model: mujoco.MjModel) -> list[int]:
    """Ids of the model's cameras that are not on the drone (an end-effector camera is one)."""
    drone = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, DRONE_BODY)
    return [i for i in range(model.ncam) if drone < 0 or model.cam_bodyid[i] != drone]


def fovy_camera(fovy_deg: float, width: int, height: int) -> Camera:
    """The pinhole (square pixels, as MuJoCo renders) of a vertical field of view (deg) at width x height px."""
    f = height / 2 / math.tan(math.radians(fovy_deg) / 2)
    return Camera(width=width, height=height, fx=f, fy=f, offset=0.0)


class CameraRenderer:
    """Renders the drone camera at the design `Camera` scaled to ``width`` px (same field of view),
    and the first arm camera (if any) at the same size."""

    def __init__(self, model: mujoco.MjModel, camera: Camera | None = None, width: int = 320):
        self.model = copy.deepcopy(model)
        self.data = mujoco.MjData(self.model)
        self.camera = (camera or Camera()).scaled(width)
        h = self.model.vis.headlight  # the world has no lights: a brighter headlight for RGB
        h.ambient[:], h.diffuse[:] = 0.45, 0.55
        quality = self.model.vis.quality  # software rendering (OSMesa): what costs, at 320 px
        quality.offsamples = 0  # no multisampling: a third of the time
        quality.numslices, quality.numstacks = 12, 8  # coarser capsules: a fifth
        quality.shadowsize = 0  # the world has no shadow-casting light
        ids = arm_cameras(self.model)
        self.ee_camera_id = ids[0] if ids else None
        self.ee_camera = (
            None
            if self.ee_camera_id is None
            else fovy_camera(float(self.model.cam_fovy[self.ee_camera_id]), self.camera.width, self.camera.height)
        )
        self._has_drone = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, DRONE_CAMERA) >= 0
        self.drone_option = view_option(hide=(DRONE_GROUP,))
        self.ee_option = view_option()
        self._renderer: mujoco.Renderer | None = None

    def _render(self, camera, option: mujoco.MjvOption) -> np.ndarray:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.camera.height, self.camera.width)
        self._renderer.update_scene(self.data, camera=camera, scene_option=option)
        return self._renderer.render()

    def _frame(self, cam_id: int, option: mujoco.MjvOption) -> Frame:
        return Frame(
            self._render(cam_id, option), self.data.cam_xpos[cam_id].copy(), self.data.cam_xmat[cam_id].reshape(3, 3)
        )

    def render(self, qpos: np.ndarray) -> dict[str, Frame]:
        """Frames of the world at ``qpos`` (the world's whole qpos vector): ``"drone"`` and, with an arm
        camera, ``"ee"``."""
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        out = {}
        if self._has_drone:
            cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, DRONE_CAMERA)
            out["drone"] = self._frame(cid, self.drone_option)
        if self.ee_camera_id is not None:
            out["ee"] = self._frame(self.ee_camera_id, self.ee_option)
        return out

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
