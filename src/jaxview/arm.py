"""`Arm`: a manipulator model (MJCF) and its forward kinematics in JAX.

The bundled Franka Panda (`assets/panda.xml`, written from Franka's DH table,
primitive collision geoms) is the default. Keypoints are MJCF sites: the
polyline base, joint 1, joint 3, joint 4, joint 6, joint 7, EE that the
objectives use. Two FK backends compute the same thing:

* ``"analytic"`` (Panda only): the DH chain of `jaxview.kinematics`, pure JAX;
  the default, cheapest inside the planner's kernels;
* ``"mjx"``: MuJoCo MJX `kinematics` on the model, for any MJCF arm.

Both are tested equal to C MuJoCo's `mj_kinematics` on the same model.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from jaxview import kinematics

PANDA_XML = Path(str(resources.files("jaxview") / "assets" / "panda.xml"))
KEYPOINT_SITES = ("kp_base", "kp_joint1", "kp_joint3", "kp_joint4", "kp_joint6", "kp_joint7", "ee")
# Franka's joint velocity limits (rad/s)
PANDA_QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])


class Arm:
    """A manipulator: MJCF model, keypoint sites, joint limits, JAX forward kinematics.

    ``arm(q)`` returns the (K, 3) keypoint polyline, so an `Arm` is what
    `ViewpointPlanner(arm=...)` expects.
    """

    def __init__(
        self,
        model: str | Path | None = None,
        keypoint_sites: tuple[str, ...] = KEYPOINT_SITES,
        backend: str | None = None,
        n_joints: int = 7,
    ):
        self.path = Path(model) if model not in (None, "panda") else PANDA_XML
        if not self.path.is_file():
            raise FileNotFoundError(f"arm model not found: {self.path}")
        try:
            self.mj_model = mujoco.MjModel.from_xml_path(str(self.path))
        except ValueError as exc:
            raise ValueError(f"{self.path}: not a loadable MJCF model: {exc}") from exc
        is_panda = self.path == PANDA_XML
        self.backend = backend or ("analytic" if is_panda else "mjx")
        if self.backend not in ("analytic", "mjx"):
            raise ValueError(f"unknown FK backend {self.backend!r}")
        if self.backend == "analytic" and not is_panda:
            raise ValueError("the analytic backend is the bundled Panda's; use backend='mjx' for other arms")
        names = [self.mj_model.site(i).name for i in range(self.mj_model.nsite)]
        missing = [s for s in keypoint_sites if s not in names]
        if missing:
            raise ValueError(f"{self.path}: keypoint sites {missing} not in the model (has {names})")
        self.site_ids = np.array([names.index(s) for s in keypoint_sites])
        if self.mj_model.njnt < n_joints or self.mj_model.nq < n_joints:  # else a broadcast error later
            raise ValueError(
                f"{self.path}: the model has {self.mj_model.njnt} joints ({self.mj_model.nq} qpos), "
                f"fewer than the arm's {n_joints}"
            )
        self.n_joints = n_joints
        self.q_min = self.mj_model.jnt_range[:n_joints, 0].copy()
        self.q_max = self.mj_model.jnt_range[:n_joints, 1].copy()
        self.qd_max = PANDA_QD_MAX[:n_joints] if is_panda else np.full(n_joints, 2.0)
        self._mjx = None

    def check_joints(self, q, where: str, field: str = "q0") -> None:
        """A SceneError unless ``q`` holds this arm's joint count of angles within its limits (rad)."""
        from jaxview.errors import SceneError

        q = np.asarray(q, float)
        if q.shape != (self.n_joints,):
            raise SceneError(f"{where}: field {field!r} must have {self.n_joints} joint angles, got {q.size}")
        out = np.flatnonzero((q < self.q_min - 1e-9) | (q > self.q_max + 1e-9))
        if out.size:
            i = int(out[0])
            raise SceneError(
                f"{where}: field {field!r}: joint {i + 1} at {q[i]:.4g} rad is outside its limits "
                f"[{self.q_min[i]:.4g}, {self.q_max[i]:.4g}]"
            )

    # ------------------------------------------------------------------ FK
    def _mjx_model(self):
        if self._mjx is None:
            from mujoco import mjx

            m = mujoco.MjModel.from_xml_path(str(self.path))
            m.geom_contype[:] = 0  # kinematics only: no collision pairs to convert
            m.geom_conaffinity[:] = 0
            mx = mjx.put_model(m, impl="jax")
            self._mjx = (mx, mjx.make_data(mx))
        return self._mjx

    def site_poses(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Keypoint site positions (K, 3) and rotation matrices (K, 3, 3)."""
        q = jnp.asarray(q)
        if self.backend == "analytic":
            frames = kinematics.panda_frames(q)
            idx = [None, 0, 2, 3, 5, 6, 8]  # base, frames 1, 3, 4, 6, 7, TCP
            eye = jnp.eye(4, dtype=q.dtype)
            T = jnp.stack([eye if i is None else frames[i] for i in idx])
            return T[:, :3, 3], T[:, :3, :3]
        from mujoco import mjx

        mx, dx = self._mjx_model()
        d = dx.replace(qpos=dx.qpos.at[: self.n_joints].set(q.astype(dx.qpos.dtype)))
        d = mjx.kinematics(mx, d)
        pos = d.site_xpos[self.site_ids].astype(q.dtype)
        rot = d.site_xmat[self.site_ids].reshape(-1, 3, 3).astype(q.dtype)
        return pos, rot

    def keypoints(self, q: jax.Array) -> jax.Array:
        """(K, 3) polyline base .. EE (m)."""
        return self.site_poses(q)[0]

    def ee_pose(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """EE position (3,) in m and rotation matrix (3, 3)."""
        pos, rot = self.site_poses(q)
        return pos[-1], rot[-1]

    __call__ = keypoints

    def hand_axis(self, q: jax.Array) -> jax.Array:
        """(3,) unit axis across the gripper: the EE site's y axis, along which the
        Panda's fingers open (the objectives' hand capsule lies along it)."""
        return self.site_poses(q)[1][-1][:, 1]

    def mujoco_keypoints(self, q: np.ndarray) -> np.ndarray:
        """Reference: the same keypoints from C MuJoCo's mj_kinematics."""
        d = mujoco.MjData(self.mj_model)
        d.qpos[: self.n_joints] = q
        mujoco.mj_kinematics(self.mj_model, d)
        return d.site_xpos[self.site_ids].copy()
