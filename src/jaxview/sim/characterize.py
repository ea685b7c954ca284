"""Drone characterisation (the paper's first step): Delta-p from tracking logs.

Given commanded and actual poses over stationary-hover and tracking segments,
Delta-p is the largest deviation per Cartesian axis (the paper incorporates
x, y, z; yaw is reported but not used). The log should be a characterisation
flight (the paper's "series of command-tracking tasks", e.g. prolonged stationary
pose tracking): in a task run the drone lags behind a command that jumps, and
that lag is not pose uncertainty. A log's ``mode`` (a simulator trajectory's, or
the hardware script's ``--flight-log``) keeps the tracking ticks only (0): moves to
an alternate (1, the command a waypoint ahead) and a fault's hover (2, rc 0 whatever
the command) are left out.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxview.config import Config
from jaxview.frames import wrap_angle
from jaxview.validate import load_npz_arrays


def deviations(commanded: np.ndarray, actual: np.ndarray, settle: int = 0) -> dict[str, float]:
    """Largest |actual - commanded| per axis (m, m, m, rad), skipping ``settle`` samples."""
    commanded, actual = np.asarray(commanded, float), np.asarray(actual, float)
    if commanded.shape != actual.shape or commanded.ndim != 2 or commanded.shape[1] != 4:
        raise ValueError(f"commanded and actual must both be (N, 4), got {commanded.shape} and {actual.shape}")
    if not (np.all(np.isfinite(commanded)) and np.all(np.isfinite(actual))):
        raise ValueError("the log holds non-finite poses")
    with np.errstate(over="ignore", invalid="ignore"):  # poses near 1e308 overflow: refused below
        err = actual[settle:] - commanded[settle:]
        if len(err) == 0:
            raise ValueError("no samples left after settling")
        err[:, 3] = wrap_angle(err[:, 3])
        m = np.abs(err).max(axis=0)
    if not np.all(np.isfinite(m)):
        raise ValueError(f"the deviations are not finite ({m.tolist()}): poses too large to subtract")
    return {"x": float(m[0]), "y": float(m[1]), "z": float(m[2]), "yaw": float(m[3])}


def characterize_log(
    path: str | Path, out: str | Path | None = None, settle_s: float = 2.0, base: Config | None = None
) -> dict[str, float]:
    """Read an npz with ``command`` and ``drone`` (N, 4) and ``t`` (N,) (the simulator's
    trajectory.npz, or a hardware log in the same layout); write dp into a config YAML."""
    data = load_npz_arrays(path, ("command", "drone", "t", "mode"))
    for k in ("command", "drone", "t"):
        if k not in data:
            raise ValueError(f"{path}: missing array {k!r}")
        if data[k].dtype.kind not in "iuf":  # bool, complex, strings, structured records, objects
            raise ValueError(f"{path}: array {k!r} must hold real numbers, got dtype {data[k].dtype}")
    t = np.asarray(data["t"], float)
    n = len(data["command"]) if data["command"].ndim else 0
    if t.ndim != 1 or len(t) != n:
        raise ValueError(f"{path}: 't' must be one time (s) per row of 'command' ({n}), got shape {t.shape}")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ValueError(f"{path}: 't' must be finite and non-decreasing (s)")
    settle = int(np.searchsorted(t, t[0] + settle_s)) if len(t) else 0
    command, drone = data["command"], data["drone"]
    if "mode" in data:  # tracking ticks only (1: a move to an alternate, 2: a fault's hover)
        mode = np.asarray(data["mode"])
        if mode.shape != t.shape:
            raise ValueError(f"{path}: 'mode' must be one value per row of 'command' ({n}), got shape {mode.shape}")
        keep = (mode == 0) & (np.arange(n) >= settle)
        command, drone, settle = np.asarray(command)[keep], np.asarray(drone)[keep], 0
    try:
        dev = deviations(command, drone, settle)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    if out is not None:
        write_dp(out, (dev["x"], dev["y"], dev["z"]), base)
    return dev


def write_dp(out: str | Path, dp, base: Config | None = None) -> None:
    """A config YAML holding Delta-p (m): ``base`` with it, or only ``cost: {dp: [...]}``
    (every other field keeps its default when loaded) without one."""
    import yaml

    if base is not None:
        base.replace(dp=tuple(dp)).dump_yaml(out)
        return
    Config(dp=tuple(dp))  # validated like any config
    Path(out).write_text(yaml.safe_dump({"cost": {"dp": [float(v) for v in dp]}}, sort_keys=False))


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


# --------------------------------------------------------------------------- rc calibration
def body_velocity(t: np.ndarray, pose: np.ndarray, smooth_s: float = 0.1) -> np.ndarray:
    """Body-frame [forward, left, up, yaw rate] velocity (m/s, rad/s) from poses (N, 4)
    at times t (N,) (s): central differences over ``smooth_s``, rotated by the yaw."""
    yaw = np.unwrap(pose[:, 3])
    dt = np.median(np.diff(t))
    h = max(1, int(round(smooth_s / dt / 2)))
    n = len(t)
    lo, hi = np.clip(np.arange(n) - h, 0, n - 1), np.clip(np.arange(n) + h, 0, n - 1)
    span = np.maximum(t[hi] - t[lo], 1e-9)
    world = np.stack([(pose[hi, k] - pose[lo, k]) / span for k in range(3)] + [(yaw[hi] - yaw[lo]) / span], 1)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1], world[:, 2], world[:, 3]], 1
    )


def first_order(u: np.ndarray, t: np.ndarray, lag_s: float) -> np.ndarray:
    """``u`` (N, k) through a first-order lag of time constant ``lag_s`` (s), sampled at t."""
    out = np.zeros_like(u, dtype=float)
    for i in range(1, len(t)):
        a = 1.0 - np.exp(-(t[i] - t[i - 1]) / lag_s)
        out[i] = out[i - 1] + a * (u[i - 1] - out[i - 1])
    return out


LAGS_S = tuple(np.linspace(0.05, 1.0, 39))  # candidate response lags (s) of the rc fit
# rows: 50 min of a 120 Hz flight log. The fit runs each lag's filter row by row in Python (about
# 15 us a row and lag here: 3-4 minutes at the cap); a 10 M-row log would take hours, so it is refused.
MAX_RC_LOG_ROWS = 360_000


def fit_rc_scale(t, rc, pose, lags_s=LAGS_S, smooth_s: float = 0.1) -> dict[str, float]:
    """The rc calibration from a log of rc commands sent (N, 4: body-frame forward, left,
    up, yaw integers) and mocap poses (N, 4) at times t (N,) (s).

    Model: the drone's body velocity follows rc / scale through a first-order lag
    (the simulated Tello's model). For each candidate lag the scale of each axis
    (forward and left pooled) is the least-squares fit of v = (1/scale) lag(rc); the
    lag with the smallest residual wins. Step commands excite it best; any flight
    with varied rc works. Returns rc per m/s (h, v), rc per rad/s (yaw), the lag
    (s) and each axis's R^2."""
    t, rc, pose = (np.asarray(a, float) for a in (t, rc, pose))
    if rc.shape != pose.shape or rc.ndim != 2 or rc.shape[1] != 4 or t.shape != (len(rc),):
        raise ValueError(f"need t (N,), rc (N, 4) and drone (N, 4); got {t.shape}, {rc.shape}, {pose.shape}")
    if len(t) > MAX_RC_LOG_ROWS:
        raise ValueError(
            f"the log has {len(t)} rows, more than the {MAX_RC_LOG_ROWS} (50 min at 120 Hz) the rc fit takes: "
            f"crop it to a stretch of varied rc commands"
        )
    if len(t) < 100 or not (np.all(np.isfinite(rc)) and np.all(np.isfinite(pose)) and np.all(np.diff(t) > 0)):
        raise ValueError("the log needs >= 100 finite samples at increasing times")
    step = float(np.median(np.diff(t)))
    if not 1e-4 <= step <= 1.0:  # nanoseconds, or a frame counter, fit nonsense scales
        raise ValueError(f"the log's median time step is {step:.3g}: t must be in seconds at a control rate")
    v = body_velocity(t, pose, smooth_s)
    axes = {"h": [0, 1], "v": [2], "yaw": [3]}
    best = None
    for lag in lags_s:
        f = first_order(rc, t, lag)
        fit, resid = {}, 0.0
        for name, idx in axes.items():
            x, y = f[:, idx].ravel(), v[:, idx].ravel()
            gain = float(x @ y / max(x @ x, 1e-12))  # m/s per rc
            r = y - gain * x
            fit[name] = (gain, 1.0 - float(r @ r) / max(float(y @ y), 1e-12))
            resid += float(r @ r) / max(float(y @ y), 1e-12)
        if best is None or resid < best[0]:
            best = (resid, lag, fit)
    _, lag, fit = best
    for name, (gain, _) in fit.items():
        if not gain > 0:
            raise ValueError(f"axis {name}: the log does not show the drone moving with its rc commands")
        if not 1.0 / gain <= 1000.0:  # the config's bound on rc per m/s (rad/s)
            raise ValueError(f"axis {name}: a fitted {1.0 / gain:.3g} rc per unit speed, beyond the 1000 allowed")
    return {
        "rc_per_mps_h": 1.0 / fit["h"][0],
        "rc_per_mps_v": 1.0 / fit["v"][0],
        "rc_per_radps": 1.0 / fit["yaw"][0],
        "lag_s": float(lag),
        **{f"r2_{k}": fit[k][1] for k in fit},
    }


def rc_step_log(seconds: float = 40.0, gains=None, seed: int = 0, hold_s: float = 1.5) -> dict[str, np.ndarray]:
    """A log of random rc steps (held ``hold_s`` s each) flown by the simulated Tello with
    the calibration in ``gains`` (a `PDGains`): what a bench characterisation records."""
    from jaxview.sim.drone import SimulatedTello, TelloParams

    params = TelloParams() if gains is None else TelloParams(gains=gains)
    drone = SimulatedTello([0.0, 0.0, 1.0, 0.0], params, seed=seed)
    rng = np.random.default_rng(seed)
    n, per = int(seconds * params.rate_hz), int(hold_s * params.rate_hz)
    steps = rng.integers(-30, 31, size=(n // per + 1, 4))
    rc = np.repeat(steps, per, axis=0)[:n].astype(float)
    pose = np.array([drone.apply_rc(r) for r in rc])
    return {"t": np.arange(n) / params.rate_hz, "rc": rc, "drone": pose}


def characterize_rc(path: str | Path) -> dict[str, float]:
    """`fit_rc_scale` on an npz log holding ``t``, ``rc`` and ``drone`` (the hardware
    run script's ``--flight-log``, or `rc_step_log`)."""
    data = load_npz_arrays(path, ("t", "rc", "drone"))
    missing = [k for k in ("t", "rc", "drone") if k not in data]
    if missing:
        raise ValueError(f"{path}: missing array(s) {missing} (an rc log holds t, rc and drone)")
    for k in ("t", "rc", "drone"):  # as characterize_log (complex rc had lost its imaginary part silently)
        if data[k].dtype.kind not in "iuf":
            raise ValueError(f"{path}: array {k!r} must hold real numbers, got dtype {data[k].dtype}")
    try:
        return fit_rc_scale(data["t"], data["rc"], data["drone"])
    except ValueError as exc:  # named with the log it is about
        raise ValueError(f"{path}: {exc}") from exc
