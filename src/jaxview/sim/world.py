"""Ground truth in MuJoCo, independent of the optimizer's hulls.

The world is the scene's planes as thin boxes, the Panda (its collision
geoms) and the drone as its true, not inflated, box. `visible` says whether
the EE lies in the camera's field of view and a ray from the true camera to
the EE hits no world geom and no arm link but the hand and fingers;
`in_collision` whether the drone box touches any world geom or arm link;
`clearance` its smallest distance to them (m).
"""

from __future__ import annotations

import math
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np

from jaxview.arm import Arm
from jaxview.camera import Camera, camera_coordinates, camera_position
from jaxview.config import Config
from jaxview.scene import Plane, Scene

HAND_GROUP = 2  # hand and fingers (panda.xml)
JUDGE_MARGIN = 3  # the wide camera sees an image 3x larger at the same focal length (the judge's gripper-alone view)
DRONE_GROUP = 4


def view_option(groups: tuple[int, ...] | None = None, hide: tuple[int, ...] = ()) -> mujoco.MjvOption:
    """A render option showing geom ``groups`` (None: every group) except ``hide``, and no
    sites (keypoint markers are not in the video)."""
    option = mujoco.MjvOption()
    option.geomgroup[:] = 1 if groups is None else 0
    for g in groups or ():
        option.geomgroup[g] = 1
    for g in hide:
        option.geomgroup[g] = 0
    option.sitegroup[:] = 0
    return option


def plane_quat(p: Plane) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of the frame (u, v, normal)."""
    R = np.stack([p.u, p.v, p.normal], axis=1)
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, R.flatten())
    return q


def world_xml(scene: Scene, arm: Arm, drone_half_size, camera: Camera | None = None) -> str:
    """MJCF of the ground-truth world: the planes as boxes, the arm, the drone box and its camera."""
    camera = camera or Camera()
    geoms = []
    for p in scene.planes:
        size = f"{p.size[0] / 2} {p.size[1] / 2} {p.thickness / 2}"
        q = " ".join(f"{c:.9g}" for c in plane_quat(p))
        pos = " ".join(f"{c:.9g}" for c in p.center)
        geoms.append(
            f'<geom name={quoteattr("plane:" + p.name)} type="box" size="{size}" pos="{pos}" quat="{q}" '
            f'group="0" contype="1" conaffinity="1" rgba="0.6 0.65 0.7 0.6"/>'
        )
    hs = " ".join(str(h) for h in drone_half_size)
    return f"""<mujoco model="jaxview-world">
  <include file={quoteattr(str(arm.path))}/>
  <visual><global offwidth="{camera.width}" offheight="{camera.height}"/></visual>
  <worldbody>
    {chr(10).join("    " + g for g in geoms)}
    <body name="drone" pos="0 0 -5">
      <freejoint/>
      <geom name="drone_box" type="box" size="{hs}" group="{DRONE_GROUP}" contype="1" conaffinity="1"
            rgba="0.2 0.4 0.9 1"/>
      {camera.mjcf("drone_cam")}
      {camera.mjcf("drone_cam_wide", JUDGE_MARGIN)}
    </body>
  </worldbody>
</mujoco>"""


class GroundTruthWorld:
    """MuJoCo world for judging views and collisions."""

    def __init__(self, scene: Scene, arm: Arm | None = None, config: Config | None = None):
        self.config = config or Config()
        self.arm = arm or Arm(scene.arm_model)
        self.camera_model = self.config.cost.camera
        self.model = mujoco.MjModel.from_xml_string(
            world_xml(scene, self.arm, self.config.cost.drone_half_size, self.camera_model)
        )
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.drone_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "drone")
        self.drone_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "drone_box")
        jnt = m.body_jntadr[self.drone_body]
        self.drone_qpos = m.jnt_qposadr[jnt]
        self.obstacles = [g for g in range(m.ngeom) if g != self.drone_geom]
        self.ee_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
        site_names = [self.arm.mj_model.site(int(i)).name for i in self.arm.site_ids]
        self.keypoint_sites = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in site_names])
        if (self.keypoint_sites < 0).any():
            raise ValueError(f"the world model lacks the arm's keypoint sites {site_names}")
        self.ray_groups = np.array([1 if g not in (HAND_GROUP, DRONE_GROUP) else 0 for g in range(6)], np.uint8)
        self.half_fov_h, self.half_fov_v = self.camera_model.half_fov()

    def set_state(self, q: np.ndarray, drone: np.ndarray) -> None:
        d = self.data
        d.qpos[: self.arm.n_joints] = q
        d.qpos[self.drone_qpos : self.drone_qpos + 3] = drone[:3]
        d.qpos[self.drone_qpos + 3 : self.drone_qpos + 7] = [math.cos(drone[3] / 2), 0, 0, math.sin(drone[3] / 2)]
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)

    @property
    def keypoints(self) -> np.ndarray:
        """(K, 3) the arm's keypoint polyline (m) in the current state, from MuJoCo's own
        kinematics (the same sites the planner's forward kinematics computes)."""
        return self.data.site_xpos[self.keypoint_sites].copy()

    @property
    def ee(self) -> np.ndarray:
        return self.data.site_xpos[self.ee_site].copy()

    def camera(self, drone: np.ndarray) -> np.ndarray:
        """Camera centre (3,) (m) of the drone at ``drone``."""
        return camera_position(np.asarray(drone, float), self.camera_model.offset)

    def in_fov(self, drone: np.ndarray) -> bool:
        """The EE lies in front of the camera and inside its field of view."""
        forward, left, up = camera_coordinates(np.asarray(drone, float), self.ee, self.camera_model.offset)
        if forward <= 0:
            return False
        return abs(math.atan2(left, forward)) <= self.half_fov_h and abs(math.atan2(up, forward)) <= self.half_fov_v

    def ray_clear(self, drone: np.ndarray) -> bool:
        cam = self.camera(drone)
        vec = self.ee - cam
        geomid = np.array([-1], np.int32)
        hit = mujoco.mj_ray(self.model, self.data, cam, vec, self.ray_groups, 1, self.drone_body, geomid)
        return hit < 0 or hit >= 1.0 - 1e-9  # distance in units of |vec|; the EE is at 1

    def visible(self, drone: np.ndarray) -> bool:
        return self.in_fov(drone) and self.ray_clear(drone)

    def in_collision(self) -> bool:
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            if self.drone_geom in (c.geom1, c.geom2) and c.dist <= 0:
                return True
        return False

    def clearance(self, distmax: float = 1.0) -> float:
        """Smallest signed distance (m) of the drone box to any obstacle, capped at distmax."""
        best = distmax
        for g in self.obstacles:
            best = min(best, mujoco.mj_geomDistance(self.model, self.data, self.drone_geom, g, distmax, None))
        return best
