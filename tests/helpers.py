"""Shared test data and builders (imported by the tests; fixtures live in conftest)."""

from pathlib import Path

import numpy as np

import jaxview as jv
from jaxview import bundled

ROOT = Path(__file__).resolve().parents[1]
PANEL_SCENE = bundled.path("scenes", "panel_workspace")

# A hand-made arm polyline (base, j1, j3, j4, j6, j7, EE) reaching towards +x.
ARM_POINTS = np.array(
    [[0, 0, 0], [0, 0, 0.333], [0, 0, 0.333], [0.08, 0, 0.65], [0.45, 0, 0.70], [0.55, 0, 0.65], [0.65, 0, 0.6]]
)


def random_plane(rng: np.random.Generator, name: str = "p", spread: float = 0.3) -> jv.Plane:
    """A random rectangle near the origin (unit normal, orthogonal u, random size and thickness)."""
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    u = np.cross(n, rng.normal(size=3))
    u /= np.linalg.norm(u)
    return jv.Plane(
        name,
        tuple(rng.uniform(-spread, spread, 3)),
        tuple(n),
        tuple(u),
        tuple(rng.uniform(0.05, 1.0, 2)),
        float(rng.uniform(0.005, 0.05)),
    )


def reset_pilot(pilot) -> None:
    """Forget a shared pilot's last command, transition and alternates (a fresh flight)."""
    from jaxview.alternates import AlternateBank

    pilot.command, pilot.transition, pilot.last_q = None, None, None
    pilot.bank = AlternateBank(pilot.config)


class BlockingStream:
    """A text stream that, once `block` is called, waits in every ``write`` until `release`,
    as a stderr pipe that nobody reads does once it is full."""

    def __init__(self):
        import threading

        self.lines: list[str] = []
        self.waiting = 0  # writes stuck behind the block
        self._open = threading.Event()
        self._open.set()

    def block(self) -> None:
        self._open.clear()

    def release(self) -> None:
        self._open.set()

    def write(self, text: str) -> int:
        if not self._open.is_set():
            self.waiting += 1
            self._open.wait()
        self.lines.append(text)
        return len(text)

    def flush(self) -> None:
        pass
