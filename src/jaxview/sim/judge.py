"""Camera-true ground truth: is the gripper in the picture the operator sees?

The paper's coders watched the drone's video and counted "a partial or no view
of the end effector" as occluded. `CameraJudge` does the same with MuJoCo: it
renders a segmentation image from the true drone camera (the `Camera`
intrinsics at reduced resolution, focal length scaled: 256 x 144 by default)
and counts the gripper's pixels (the hand and finger geoms, group 2 of the
bundled Panda), against a segmentation render of the gripper alone from a
camera that sees an image ``JUDGE_MARGIN`` times larger at the same focal
length. The gripper-alone count is therefore the gripper's whole projected
area, the part outside the real frame included, so what lies outside the
frame counts as hidden.

A frame is occluded when under half of the gripper's pixels are visible
(``OCCLUDED_BELOW``); the same fraction is measured for the finger geoms
("how much of the fingertips is seen"), against a render of the fingers
without the hand, so fingers hidden behind the hand count as hidden. A gripper behind the camera, or
too far to cover one pixel, has no pixels and counts as hidden.

It reads the world's current state: call `GroundTruthWorld.set_state` first.
Close the judge (or use it as a context manager) before the process exits:
the OSMesa renderer must be released.
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np

from jaxview.sim.world import DRONE_GROUP, HAND_GROUP, JUDGE_MARGIN, GroundTruthWorld, view_option

OCCLUDED_BELOW = 0.5  # a frame is occluded when under half the gripper is visible
JUDGE_WIDTH = 256  # px, the judged image's width (height and focal length scaled to match)
_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)  # a plain int: comparing an array with the enum is elementwise Python


@dataclasses.dataclass(frozen=True)
class ViewJudgement:
    """What the drone camera shows of the gripper in one frame."""

    gripper_fraction: float  # visible gripper pixels / the gripper's whole projected pixels (0..1)
    fingertip_fraction: float  # the same for the finger geoms
    gripper_pixels: int  # visible gripper pixels in the judged image
    total_pixels: int  # the gripper's projected pixels, in frame or not (0 when none of it is in frame)

    @property
    def occluded(self) -> bool:
        return self.gripper_fraction < OCCLUDED_BELOW


class CameraJudge:
    """Segmentation renders from the drone camera of a `GroundTruthWorld`."""

    def __init__(self, world: GroundTruthWorld, width: int = JUDGE_WIDTH):
        self.world = world
        # its own copy of the model: `_fingers_alone` hides the hand in it for a moment, and nothing
        # else reading the world's model (on any thread) should see that
        self.model = m = copy.deepcopy(world.model)
        cam = world.camera_model.scaled(width)
        self.camera = cam
        self.view = mujoco.Renderer(m, cam.height, cam.width)
        self.wide = mujoco.Renderer(m, cam.height * JUDGE_MARGIN, cam.width * JUDGE_MARGIN)
        for r in (self.view, self.wide):  # each geom drawn in its own colour, segid + 1 in 24 bits of RGB
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
            r.scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        self.gripper = np.flatnonzero(m.geom_group == HAND_GROUP)
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or "" for g in self.gripper]
        self.fingers = np.array([g for g, n in zip(self.gripper, names, strict=True) if "finger" in n], int)
        if self.gripper.size == 0:
            raise ValueError("the arm model has no gripper geoms (group 2): nothing to judge")
        # every geom group (MuJoCo shows only groups 0-2 by default; the arm links are group 3) but the
        # drone's own box, which the camera sits inside; no sites (keypoint markers are not in the video)
        self.scene_all = view_option(hide=(DRONE_GROUP,))
        self.scene_gripper = view_option(groups=(HAND_GROUP,))

    def _render_counts(self, renderer: mujoco.Renderer, camera: str, option: mujoco.MjvOption):
        """Pixels per geom (ngeom,) in a segmentation render, and whether any geom touches the
        image border. Decoded here from the ID colours (MuJoCo's own segmentation output
        remaps every pixel to an (H, W, 2) array first, which cost more than the render)."""
        renderer.update_scene(self.world.data, camera=camera, scene_option=option)
        rgb = renderer.render()
        ids = rgb[..., 0].astype(np.int32) | (rgb[..., 1].astype(np.int32) << 8) | (rgb[..., 2].astype(np.int32) << 16)
        scene = renderer.scene
        n = scene.ngeom
        geom_of = np.full(n + 1, -1, np.int64)  # segid + 1 -> geom id (-1: background, or drawn but not a geom)
        for g in scene.geoms[:n]:
            if 0 <= g.segid < n and g.objtype == _GEOM:
                geom_of[g.segid + 1] = g.objid
        per_segment = np.bincount(ids.ravel(), minlength=n + 1)[: n + 1]
        is_geom = geom_of >= 0
        counts = np.bincount(geom_of[is_geom], weights=per_segment[is_geom], minlength=self.model.ngeom)
        counts = counts.astype(np.int64)
        edges = np.concatenate([ids[0], ids[-1], ids[:, 0], ids[:, -1]])
        border = bool(is_geom[edges[edges <= n]].any())
        return counts, border

    def judge(self) -> ViewJudgement:
        """The gripper's visible fraction in the current state's drone-camera image.

        Four renders at most: the scene and the gripper alone from the drone camera; if
        the gripper alone touches the image border, also the gripper alone from the wide
        camera, for the part outside the frame; and the fingers alone, unless no finger
        pixel is visible (then their fraction is 0 without it)."""
        m, d = self.model, self.world.data
        mujoco.mj_camlight(m, d)  # camera poses (mj_kinematics leaves them)
        visible, _ = self._render_counts(self.view, "drone_cam", self.scene_all)
        alone, cut = self._render_counts(self.view, "drone_cam", self.scene_gripper)
        if cut:  # the gripper alone touches the frame's border: measure its whole projection
            alone, _ = self._render_counts(self.wide, "drone_cam_wide", self.scene_gripper)

        # no finger pixel visible: the fingertip fraction is 0 whatever the fingers-alone count (no render)
        fingers_seen = bool(self.fingers.size) and bool(visible[self.fingers].sum() > 0)
        fingers_alone = self._fingers_alone(wide=cut) if fingers_seen else alone

        def fraction(geoms: np.ndarray, whole: np.ndarray) -> float:
            total = int(whole[geoms].sum())
            return float(min(1.0, visible[geoms].sum() / total)) if total else 0.0

        return ViewJudgement(
            fraction(self.gripper, alone),
            fraction(self.fingers, fingers_alone) if fingers_seen else 0.0,
            int(visible[self.gripper].sum()),
            int(alone[self.gripper].sum()),
        )

    def _fingers_alone(self, wide: bool) -> np.ndarray:
        """Pixel counts of the fingers rendered without the hand (so the hand hiding them counts as hidden)."""
        rgba = self.model.geom_rgba
        others = np.setdiff1d(self.gripper, self.fingers)
        alpha = rgba[others, 3].copy()
        rgba[others, 3] = 0.0  # MuJoCo does not draw fully transparent geoms
        try:
            renderer, camera = (self.wide, "drone_cam_wide") if wide else (self.view, "drone_cam")
            return self._render_counts(renderer, camera, self.scene_gripper)[0]
        finally:
            rgba[others, 3] = alpha

    def close(self) -> None:
        for r in (self.view, self.wide):
            r.close()

    def __enter__(self) -> CameraJudge:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
