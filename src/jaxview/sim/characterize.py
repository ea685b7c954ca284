"""Drone characterisation (the paper's first step): Delta-p from tracking logs.

Given commanded and actual poses over stationary-hover and tracking segments,
Delta-p is the largest deviation per Cartesian axis (the paper incorporates
x, y, z; yaw is reported but not used).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxview.config import Config
from jaxview.frames import wrap_angle


def deviations(commanded: np.ndarray, actual: np.ndarray, settle: int = 0) -> dict[str, float]:
    """Largest |actual - commanded| per axis (m, m, m, rad), skipping ``settle`` samples."""
    commanded, actual = np.asarray(commanded, float), np.asarray(actual, float)
    if commanded.shape != actual.shape or commanded.ndim != 2 or commanded.shape[1] != 4:
        raise ValueError(f"commanded and actual must both be (N, 4), got {commanded.shape} and {actual.shape}")
    if not (np.all(np.isfinite(commanded)) and np.all(np.isfinite(actual))):
        raise ValueError("the log holds non-finite poses")
    err = actual[settle:] - commanded[settle:]
    if len(err) == 0:
        raise ValueError("no samples left after settling")
    err[:, 3] = wrap_angle(err[:, 3])
    m = np.abs(err).max(axis=0)
    return {"x": float(m[0]), "y": float(m[1]), "z": float(m[2]), "yaw": float(m[3])}


def characterize_log(
    path: str | Path, out: str | Path | None = None, settle_s: float = 2.0, base: Config | None = None
) -> dict[str, float]:
    """Read an npz with ``command`` and ``drone`` (N, 4) and ``t`` (N,) (the simulator's
    trajectory.npz, or a hardware log in the same layout); write dp into a config YAML."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: np.asarray(npz[k]) for k in ("command", "drone", "t") if k in npz.files}
    except Exception as exc:  # numpy and zipfile raise several types for a corrupt or non-npz file
        raise ValueError(f"{path}: not a readable npz log: {type(exc).__name__}: {exc}") from exc
    for k in ("command", "drone", "t"):
        if k not in data:
            raise ValueError(f"{path}: missing array {k!r}")
    t = np.asarray(data["t"], float)
    settle = int(np.searchsorted(t, t[0] + settle_s)) if len(t) else 0
    dev = deviations(data["command"], data["drone"], settle)
    if out is not None:
        cfg = (base or Config()).replace(dp=(dev["x"], dev["y"], dev["z"]))
        cfg.dump_yaml(out)
    return dev


def hover_log(seconds: float = 30.0, seed: int = 0, rate_hz: float = 120.0) -> dict[str, np.ndarray]:
    """A stationary-hover then tracking log from the simulated Tello (for tests and demos)."""
    from jaxview.sim.drone import SimulatedTello

    drone = SimulatedTello([0.0, 0.0, 1.0, 0.0], seed=seed)
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    cmd = np.zeros((n, 4))
    cmd[:, 2] = 1.0
    cmd[n // 2 :, 0] = 0.02 * np.sin(0.5 * t[n // 2 :])  # slow tracking in the second half
    actual = np.array([drone.tick(c) for c in cmd])
    return {"t": t, "command": cmd, "drone": actual}
