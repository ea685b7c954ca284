"""Simulation: a Tello-like drone, a MuJoCo ground-truth world, the paper's tasks, the loop."""

from jaxview.sim.drone import SimulatedTello, TelloParams
from jaxview.sim.tasks import Task, TaskError, load_task
from jaxview.sim.world import GroundTruthWorld

__all__ = ["GroundTruthWorld", "SimulatedTello", "Task", "TaskError", "TelloParams", "load_task"]
