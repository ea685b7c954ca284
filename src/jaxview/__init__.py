"""jaxview: JAX-vectorized drone viewpoints for remote robot manipulation.

Implements Senft, Hagenow et al., "A Method For Automated Drone Viewpoints to
Support Remote Robot Manipulation" (METHOD and IMPLEMENTATION sections).
"""

from jaxview.alternates import AlternateBank, Transition
from jaxview.arm import Arm
from jaxview.config import Config
from jaxview.ik import IK
from jaxview.objectives import Context, cost_terms, make_context, total_cost, weighted_cost
from jaxview.planner import Alternates, ViewpointPlanner
from jaxview.scene import Plane, Planes, Scene, SceneError, Target, load_scene, scene_from_dict

__all__ = [
    "AlternateBank",
    "Alternates",
    "Arm",
    "Config",
    "IK",
    "Context",
    "Plane",
    "Planes",
    "Scene",
    "SceneError",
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
__version__ = "0.1.0"
