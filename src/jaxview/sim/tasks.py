"""Task files: a scene and a list of EE steps (format: README, "File formats").

Each step has ``target`` (a scene target name) or ``position`` [x, y, z],
optional ``rpy`` (rad, EE orientation), ``duration`` (s to get there) and
``dwell`` (s to stay). Without ``rpy`` the gripper points into the nearest
plane. `plan_goals` turns a task into EE goals at the control rate (minimum
jerk between steps).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from jaxview import bundled
from jaxview.frames import exp_so3, rpy_matrix
from jaxview.scene import Scene, SceneError, load_scene
from jaxview.validate import MAX_COORD, number, numbers, read_yaml

MAX_STEP_S = 3600.0  # s: a step's duration or dwell (the paper's tasks take minutes)
MAX_STEPS = 1000
MAX_TASK_S = 7200.0  # s: a task's steps in all (the paper's take under 5 minutes)
_STEP_KEYS = {"target", "position", "rpy", "duration", "dwell", "name"}


class TaskError(ValueError):
    """A task file is malformed or cannot be executed; the message names the step."""


@dataclasses.dataclass(frozen=True)
class Step:
    name: str
    position: np.ndarray  # (3,) m
    rotation: np.ndarray  # (3, 3)
    duration: float  # s
    dwell: float  # s


@dataclasses.dataclass(frozen=True)
class Task:
    name: str
    scene: Scene
    steps: tuple[Step, ...]
    source: str

    @property
    def duration(self) -> float:
        return float(sum(s.duration + s.dwell for s in self.steps))


def pointing_into(normal: np.ndarray) -> np.ndarray:
    """EE rotation whose z axis (the gripper's approach) points along -normal,
    with its x axis as close to world -z... or world x for horizontal planes."""
    z = -np.asarray(normal, float)
    ref = np.array([0.0, 0.0, -1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = ref - z * (ref @ z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def nearest_plane_normal(scene: Scene, point: np.ndarray) -> np.ndarray:
    best, normal = math.inf, np.array([0.0, 0.0, 1.0])
    for p in scene.planes:
        d = np.linalg.norm(point - p.closest_point(point))
        if d < best:
            best, normal = d, np.asarray(p.normal)
    return normal


def load_task(path: str | Path, scene: Scene | None = None) -> Task:
    """Read and validate a task file (or a bundled task by name, ``"task2"``); the
    scene path is relative to the task file."""
    path = bundled.resolve(path, "tasks")
    data = read_yaml(path, "task", TaskError)
    if not isinstance(data, dict):
        raise TaskError(f"{path}: a task must be a mapping")
    unknown = sorted(map(str, set(data) - {"name", "scene", "steps"}))
    if unknown:
        raise TaskError(f"{path}: unknown field(s) {unknown}")
    if scene is None:
        if "scene" not in data:
            raise TaskError(f"{path}: missing field 'scene'")
        try:
            scene = load_scene(path.parent / str(data["scene"]))
        except SceneError as exc:
            raise TaskError(f"{path}: {exc}") from exc
    steps_raw = data.get("steps")
    if not isinstance(steps_raw, list) or not steps_raw:
        raise TaskError(f"{path}: 'steps' must be a non-empty list")
    if len(steps_raw) > MAX_STEPS:
        raise TaskError(f"{path}: {len(steps_raw)} steps, more than the {MAX_STEPS} a task may have")
    steps = []
    for i, s in enumerate(steps_raw):
        where = f"{path}: step #{i + 1}"
        if not isinstance(s, dict):
            raise TaskError(f"{where}: must be a mapping")
        bad = sorted(map(str, set(s) - _STEP_KEYS))
        if bad:
            raise TaskError(f"{where}: unknown field(s) {bad}")
        if ("target" in s) == ("position" in s):
            raise TaskError(f"{where}: give exactly one of 'target' or 'position'")
        if "target" in s:
            try:
                pos = np.asarray(scene.target(str(s["target"])).position, float)
            except SceneError as exc:
                raise TaskError(f"{where}: {exc}") from exc
            name = str(s.get("name", s["target"]))
        else:
            pos = np.asarray(numbers(s["position"], 3, where, "position", TaskError, lo=-MAX_COORD, hi=MAX_COORD))
            name = str(s.get("name", f"step-{i + 1}"))
        if "rpy" in s:
            rot = rpy_matrix(numbers(s["rpy"], 3, where, "rpy", TaskError, lo=-4 * math.pi, hi=4 * math.pi))
        else:
            rot = pointing_into(nearest_plane_normal(scene, pos))
        duration = number(s.get("duration", 5.0), where, "duration", TaskError, lo=0.0, lo_open=True, hi=MAX_STEP_S)
        dwell = number(s.get("dwell", 2.0), where, "dwell", TaskError, lo=0.0, hi=MAX_STEP_S)
        steps.append(Step(name, pos, rot, float(duration), float(dwell)))
    total = sum(s.duration + s.dwell for s in steps)
    if total > MAX_TASK_S:  # the simulator plans every 10 ms goal of the task before it starts
        raise TaskError(f"{path}: the steps last {total:.0f} s in all, more than the {MAX_TASK_S:.0f} s a task may")
    return Task(str(data.get("name", path.stem)), scene, tuple(steps), str(path))


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def slerp_matrix(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    """Rotation s of the way from R0 to R1 (geodesic)."""
    Rrel = R0.T @ R1
    cos = np.clip((np.trace(Rrel) - 1) / 2, -1, 1)
    theta = math.acos(cos)
    if theta < 1e-9:
        return R0.copy()
    w = np.array([Rrel[2, 1] - Rrel[1, 2], Rrel[0, 2] - Rrel[2, 0], Rrel[1, 0] - Rrel[0, 1]])
    if np.linalg.norm(w) < 1e-9:  # theta ~ pi: any perpendicular axis of the symmetric part
        vals, vecs = np.linalg.eigh((Rrel + Rrel.T) / 2)
        axis = vecs[:, np.argmax(vals)]
    else:
        axis = w / np.linalg.norm(w)
    return R0 @ exp_so3(axis * theta * s)


def plan_goals(task: Task, p_start: np.ndarray, R_start: np.ndarray, rate_hz: float):
    """EE goals per tick: positions (N, 3), rotations (N, 3, 3), step index (N,)."""
    pos, rot, idx = [], [], []
    p_prev, R_prev = np.asarray(p_start, float), np.asarray(R_start, float)
    for k, step in enumerate(task.steps):
        n_move = max(1, int(round(step.duration * rate_hz)))
        for j in range(1, n_move + 1):
            s = float(minimum_jerk(np.asarray(j / n_move)))
            pos.append(p_prev + s * (step.position - p_prev))
            rot.append(slerp_matrix(R_prev, step.rotation, s))
            idx.append(k)
        for _ in range(int(round(step.dwell * rate_hz))):
            pos.append(step.position.copy())
            rot.append(step.rotation.copy())
            idx.append(k)
        p_prev, R_prev = step.position, step.rotation
    return np.asarray(pos), np.asarray(rot), np.asarray(idx)
