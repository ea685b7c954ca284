"""Shared fixtures. float64 is enabled so tests can compare float32 with float64;
the library itself creates float32 arrays unless asked otherwise."""

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")

from jaxview import xla_flags  # before JAX starts: fast MJX kinematics on the CPU

xla_flags.configure()

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
import pytest

import jaxview as jv

ROOT = Path(__file__).resolve().parents[1]
PANEL_SCENE = ROOT / "examples" / "scenes" / "panel_workspace.yaml"


@pytest.fixture(scope="session")
def panel_scene() -> jv.Scene:
    return jv.load_scene(PANEL_SCENE)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


def random_plane(rng: np.random.Generator, name: str = "p", spread: float = 0.3) -> jv.Plane:
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    u = np.cross(n, rng.normal(size=3))
    u /= np.linalg.norm(u)
    return jv.Plane(name, tuple(rng.uniform(-spread, spread, 3)), tuple(n), tuple(u),
                    tuple(rng.uniform(0.05, 1.0, 2)), float(rng.uniform(0.005, 0.05)))


# A hand-made arm polyline (base, j1, j3, j4, j6, j7, EE) reaching towards +x.
ARM_POINTS = np.array([[0, 0, 0], [0, 0, 0.333], [0, 0, 0.333], [0.08, 0, 0.65],
                       [0.45, 0, 0.70], [0.55, 0, 0.65], [0.65, 0, 0.6]])
