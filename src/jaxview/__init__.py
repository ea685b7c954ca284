"""jaxview: JAX-vectorized drone viewpoints for remote robot manipulation.

Implements Senft, Hagenow et al., "A Method For Automated Drone Viewpoints to
Support Remote Robot Manipulation" (METHOD and IMPLEMENTATION sections).
"""

import os

# Headless by default: MuJoCo picks its OpenGL backend when it is first imported, and
# the simulator's camera judge renders offscreen (Debian's libosmesa6). A display
# (DISPLAY) or an explicit MUJOCO_GL keeps MuJoCo's own choice.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "osmesa"

from jaxview.alternates import AlternateBank, Transition  # noqa: E402
from jaxview.arm import Arm
from jaxview.camera import Camera
from jaxview.config import BankParams, Config, CostParams, PDGains, Rates, SearchParams
from jaxview.ik import IK
from jaxview.objectives import cost_terms, total_cost, weighted_cost
from jaxview.pilot import Pilot
from jaxview.planner import ViewpointPlanner
from jaxview.scene import Plane, Scene, SceneError, Target, load_scene, scene_from_dict
from jaxview.types import Alternates, ArmState, Context, IKWeights, Planes, SolveInfo, Status, StepResult, make_context

__all__ = [
    "AlternateBank",
    "Alternates",
    "Arm",
    "ArmState",
    "BankParams",
    "Camera",
    "Config",
    "Context",
    "CostParams",
    "IK",
    "IKWeights",
    "PDGains",
    "Pilot",
    "Plane",
    "Planes",
    "Rates",
    "Scene",
    "SceneError",
    "SearchParams",
    "SolveInfo",
    "Status",
    "StepResult",
    "Target",
    "Transition",
    "ViewpointPlanner",
    "cost_terms",
    "load_scene",
    "make_context",
    "scene_from_dict",
    "total_cost",
    "weighted_cost",
]
__version__ = "0.2.0"
