"""The recording's entity paths (one place, shared by the simulator, the hardware run and the blueprint).

World frame = manipulator base frame, z up, metres. ``DRONE_IMAGE`` is the entity the hardware's
`jaxview.hw.video.RerunSink` logs the Tello's frames to, so one blueprint serves both.
"""

from __future__ import annotations

# static scene
PLANES = "world/planes"  # Mesh3D, translucent rectangles
PLANE_EDGES = "world/plane_edges"  # LineStrips3D, labelled
TARGETS = "world/targets"  # Points3D, labelled

# the arm
ARM_COLLISION = "world/arm/collision_hull"  # Capsules3D: polyline base .. EE, radius = robot width
ARM_OCCLUSION = "world/arm/occlusion_hull"  # Capsules3D (wireframe): base .. the occlusion reach past joint 7
ARM_AXIS = "world/arm/keypoints"  # LineStrips3D: the keypoint polyline
EE = "world/ee"  # Transform3D: the end effector (the EE view's eye tracks it)
EE_MARKER = "world/ee/marker"  # Points3D (static, in the EE frame)

# the drone
DRONE_BOX = "world/drone"  # Boxes3D: the true drone box (yawed)
COMMAND_BOX = "world/command"  # Boxes3D (wireframe): the planner's collision cuboid (box + Delta-p) at the command
VIEWING_HULL = "world/viewing_hull"  # Mesh3D: hull of the Delta-p cuboid at the camera and the EE
VIEWING_RAYS = "world/viewing_hull/rays"  # LineStrips3D: its 9 spanning rays (what c6 and c7 measure)
DRONE = "drone"  # Transform3D: the drone body (true pose)
DRONE_CAMERA = "drone/camera"  # Transform3D (static, camera offset) + Pinhole (static, the design Camera)
DRONE_IMAGE = "drone/camera/image"  # EncodedImage (JPEG): the drone camera's video
EE_CAMERA = "ee/camera"  # Transform3D + Pinhole: the arm's own camera, if its model has one
EE_IMAGE = "ee/camera/image"  # EncodedImage

# alternates and moves
ALTERNATES = "world/alternates"  # Points3D, ranked, labelled "#k cost"; the highlighted one larger, yellow
ALTERNATE_VIEWS = "world/alternates/views"  # Arrows3D: each alternate's viewing direction
TRANSITION = "world/transition"  # LineStrips3D: the path of a move to an alternate (cleared when done)
TRANSITION_TARGET = "world/transition/target"  # Points3D: its current waypoint

# cost map at EE height
COST_MAP = "cost_map"
COST_MAP_IMAGE = "cost_map/image"  # Image: log-scaled view + collision cost, north up
COST_MAP_MARKS = "cost_map/marks"  # Points2D: drone, command (local minimum), EE, cheapest cell, alternates
COST_PLANE = "world/cost_map"  # Mesh3D: the same image as a textured plane at EE height

# time series
COST = "cost"  # cost/c1 .. cost/c9, cost/fov: Scalars, one entity per weighted term
METRICS = "metrics"
VIEW_COST = "metrics/view_cost"  # Scalars: c1..c7 + fov at the drone's pose

# mapping (jaxview planes)
MAP_CLOUD = "map/cloud"
MAP_RECTANGLES = "map/rectangles"


def term(name: str) -> str:
    """The time series of one weighted cost term (``c1`` .. ``c9``, ``fov``)."""
    return f"{COST}/{name}"


def metric(name: str) -> str:
    """The time series of one flag or metric (``visible``, ``occluded``, ``collision``, ...)."""
    return f"{METRICS}/{name}"
