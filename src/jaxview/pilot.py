"""`Pilot`: the run-loop core shared by the simulator and the hardware script.

One object owns the planner, the IK, the alternate bank and the transition
to a selected alternate, and offers the loop's verbs; the shells around it
(`jaxview.sim.loop`, `jaxview.hw.run`) only read sensors, write actuators
and keep time:

    pilot = Pilot(scene, config)
    pilot.warm_up(pose, q)                    # compile before the loop starts
    every 1/local_hz:                         # 100 Hz
        if not pilot.moving:
            q_target = pilot.follow(q, p_goal, R_goal)   # IK: the arm's next joints
        result = pilot.tick(pose, q)          # local step, or the transition's waypoint
    every 1/global_hz:                        # 5 Hz, may run on another thread
        pilot.refresh(pose, q)                # global search -> bank (merge, re-score)
    on the operator's word:
        pilot.toggle(+1); pilot.select(pose)  # highlight, then fly to an alternate

While moving to an alternate the arm is frozen (as in the paper): `follow`
is not called and `tick` returns the transition's waypoints with
`Status.MOVING`. The bank is guarded by a lock, so `refresh` may run on a
search thread while `tick`, `toggle` and `select` run on the control thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import jax
import numpy as np

from jaxview.alternates import AlternateBank, Transition
from jaxview.arm import Arm
from jaxview.config import Config
from jaxview.ik import IK
from jaxview.planner import CLEARANCE_MIN_BATCH, ViewpointPlanner, shared_arm
from jaxview.scene import Scene
from jaxview.transition import grid_points, plan_move
from jaxview.types import Alternates, StepResult

log = logging.getLogger("jaxview.pilot")


class Pilot:
    """The planner, IK, alternate bank and transition for one scene.

    ``config``: defaults to `Config.for_scene(scene)`; a config that keeps the default
    workspace searches the scene's (`Config.resolve_for_scene`). ``planner_config``: what
    the optimizer uses, if different (e.g. Delta-p = 0 for an ablation while the
    bank and rates follow ``config``). ``seed``: the global search's PRNG seed.
    ``clock``: the bank's clock (s); the simulator passes simulated time.
    ``search_device``: an XLA device for the global search (None: the default).
    """

    def __init__(
        self,
        scene: Scene,
        config: Config | None = None,
        *,
        planner_config: Config | None = None,
        arm: Arm | None = None,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
        search_device=None,
    ):
        self.scene = scene
        self.config = Config.resolve_for_scene(scene, config)
        self.arm = arm or shared_arm(scene.arm_model)
        self.planner = ViewpointPlanner(scene, planner_config or self.config, arm=self.arm)
        self.ik = IK(self.arm, rate_hz=self.config.rates.local_hz, posture=scene.q0)  # null-space posture: q0
        self.bank = AlternateBank(self.config, clock=clock)
        self.key = jax.random.PRNGKey(seed)
        self.search_device = search_device
        self.command: np.ndarray | None = None
        self.transition: Transition | None = None
        self.refused: tuple | None = None  # (entry, path) of the last select that found no clear path
        self.last_q = None  # the arm state of the last tick (what a move is planned around)
        self._move_progress = (-1, (np.inf, 0), (np.inf, 0))  # waypoint, (closest m, ticks since) of command, drone
        self.lock = threading.Lock()

    # ------------------------------------------------------------------ set-up
    def warm_up(self, pose, q, arm_ik: bool = True) -> float:
        """Compile the step, the IK, the search and the cost on this pose (nothing is
        stored, the PRNG key is not advanced). ``arm_ik=False`` leaves out the per-tick IK
        and its recovery, for a caller that never calls `follow` (the simulator computes the
        arm's path ahead with `IK.solve_goals`). Returns the seconds it took."""
        t0 = time.perf_counter()
        pose = np.asarray(pose, float)
        self.planner.step(pose, pose, q)
        self.planner.track(pose, pose, pose, q)
        search = self.config.search
        n_grid = len(grid_points(search.workspace_min, search.workspace_max))
        # the move planner's sample counts (padded to powers of two from 256): its ends and path legs
        # (2 cm samples of paths up to 40 m) and its grid; a compile during a move would stall the loop
        for n in (CLEARANCE_MIN_BATCH, 512, 1024, 2048, n_grid):
            self.planner.clearance(np.repeat(pose[None], n, axis=0), q)
        if arm_ik and np.ndim(q) == 1:  # joint angles (not keypoints): the IK tick, its recovery and reach check
            self.ik.warm_up(q)
        self._search(self.key, pose, q)
        jax.random.split(self.key)  # refresh's key split (its result is dropped)
        self.planner.cost(pose, q)
        # what `refresh` runs on the search device compiles there (a compile in flight stalls the loop)
        self._on_search_device(self.planner.costs, pose[None], q, pad_to=self.config.bank.keep)
        return time.perf_counter() - t0

    # ------------------------------------------------------------------ the 100 Hz tick
    @property
    def moving(self) -> bool:
        """True while flying the transition to a selected alternate (the arm is frozen)."""
        return self.transition is not None

    def follow(self, q, p_goal, R_goal) -> np.ndarray:
        """The arm's next joint angles (rad) towards the EE goal (m, rotation matrix), one IK tick."""
        return self.ik.solve(q, p_goal, R_goal)

    def tick(self, pose, q) -> StepResult:
        """The drone command for this tick, from the measured ``pose`` and the arm's
        joint angles ``q``: the local step warm-started on the last command, or,
        while moving, the transition's current waypoint."""
        pose = np.asarray(pose, float)
        self.last_q = q
        if self.command is None:
            self.command = pose.copy()
        if self.transition is not None:
            waypoint = self.transition.advance(pose)
            if self.transition.done or self._move_stalled(pose, waypoint):
                self.transition = None
            result = self.planner.track(pose, self.command, waypoint, q)
        else:
            result = self.planner.step_result(pose, self.command, q)
        self.command = result.command
        return result

    def _move_stalled(self, pose, waypoint) -> bool:
        """True when the move has stopped making progress, and the local step should take
        over where the drone is: the command (deterministic, unlike the wobbling drone) has
        not come 1 cm closer to a waypoint it has not reached for 1 s (the tracking solve
        settled where c1/c2 balance the pull, e.g. an alternate close to a plane), or the
        drone has not come 1 cm closer for 5 s."""
        tr = self.transition
        tol = tr.tolerance if tr.index == len(tr.waypoints) - 1 else tr.corner
        cmd = pose if self.command is None else self.command
        d_cmd = float(np.linalg.norm(np.asarray(cmd)[:3] - np.asarray(waypoint)[:3]))
        d_drone = float(np.linalg.norm(np.asarray(pose)[:3] - np.asarray(waypoint)[:3]))
        index, (best_c, since_c), (best_d, since_d) = self._move_progress
        if index != tr.index:
            self._move_progress = (tr.index, (d_cmd, 0), (d_drone, 0))
            return False
        since_c = 0 if d_cmd < best_c - 0.01 or d_cmd <= tol else since_c + 1
        since_d = 0 if d_drone < best_d - 0.01 else since_d + 1
        best_c, best_d = (
            (min(best_c, d_cmd) if since_c == 0 else best_c),
            (min(best_d, d_drone) if since_d == 0 else best_d),
        )
        self._move_progress = (index, (best_c, since_c), (best_d, since_d))
        hz = self.config.rates.local_hz
        return since_c > 1.0 * hz or since_d > 5.0 * hz

    # ------------------------------------------------------------------ the 5 Hz refresh
    def _on_search_device(self, fn, *args, **kwargs):
        if self.search_device is None:
            return fn(*args, **kwargs)
        with jax.default_device(self.search_device):
            return fn(*args, **kwargs)

    def _search(self, key, pose, q, seeds=None) -> Alternates:
        return self._on_search_device(self.planner.search, key, pose, q, seeds=seeds)

    def warm_starts(self) -> np.ndarray | None:
        """The poses (S, 4) the next search re-optimises: the ``bank.warm_starts`` best stored
        alternates not yet expired (None when that is 0: the paper's search, random starts only).
        A re-optimised alternate is merged back with a new time stamp, so it stays while it is
        among the best."""
        n = self.config.bank.warm_starts
        if n == 0:
            return None
        with self.lock:
            return self.bank.best_poses(n)

    def refresh(self, pose, q) -> Alternates:
        """Global search from ``pose`` with the arm at ``q``; merge the results into
        the bank and re-score every stored alternate against this arm state. The
        search and the scoring run on the search device, outside the bank's lock."""
        alts = self.search_from(pose, q)
        self.merge(alts, q)
        return alts

    def search_from(self, pose, q, seeds: np.ndarray | str | None = "bank") -> Alternates:
        """The global search alone (the bank is read, not changed), with the next key of the
        pilot's PRNG sequence, so that a search started on another thread and merged later
        (`merge`) gives the same alternates as `refresh` would. ``seeds``: its warm starts
        (S, 4); by default the bank's (`warm_starts`) as of this call. A caller that runs the
        search on another thread takes `warm_starts` when it starts the search, so the result
        does not depend on when the thread gets to read the bank."""
        if isinstance(seeds, str):
            if seeds != "bank":
                raise ValueError(f"seeds must be poses (S, 4), None or 'bank', got {seeds!r}")
            seeds = self.warm_starts()
        self.key, sub = jax.random.split(self.key)
        return self._search(sub, pose, q, seeds)

    def merge(self, alts: Alternates, q) -> None:
        """Merge a search's alternates into the bank and re-score every stored alternate
        against the arm at ``q``, in one batched cost call."""
        poses, costs = np.asarray(alts.poses), np.asarray(alts.costs)
        with self.lock:
            self.bank.update(poses, costs)
            entries = list(self.bank.entries)
        poses = np.array([e.pose for e in entries]).reshape(-1, 4)
        scores = self._on_search_device(self.planner.costs, poses, q, pad_to=self.config.bank.keep)
        with self.lock:
            self.bank.set_costs(entries, list(scores))

    # ------------------------------------------------------------------ the operator's choices
    def toggle(self, step: int = 1):
        """Highlight the next (+1) or previous (-1) alternate; returns its entry or None."""
        with self.lock:
            return self.bank.toggle(step)

    def highlighted_pose(self) -> np.ndarray | None:
        """A copy of the highlighted alternate's pose (None when the bank is empty)."""
        with self.lock:
            entry = self.bank.highlighted
            return None if entry is None else entry.pose.copy()

    def select(self, pose, index: int | None = None, q=None) -> Transition | None:
        """Fly to the highlighted alternate (or the one at ``index``, 0 = best):
        plans a collision-aware path (`jaxview.transition.plan_move`) against the arm at
        ``q`` (default: the last one ticked), starts the transition and returns it, or
        None if the bank is empty or a transition is already under way. An alternate within
        the bank's ``merge_radius`` of ``pose`` is the view the drone already has: it is
        skipped for the next one (a move there would end at once).

        When no clear path exists (`plan_move`'s flag), the drone does not fly: the
        alternate is dropped from the bank, ``refused`` holds it and its nearest path (for the
        caller's log or display), a warning is logged, and None is returned."""
        self.refused = None
        if self.transition is not None:
            return None
        pose = np.asarray(pose, float)
        arm_q = np.asarray(self.scene.q0 if q is None and self.last_q is None else self.last_q if q is None else q)
        if not (np.isfinite(pose).all() and np.isfinite(arm_q).all()):
            log.warning("select: the drone pose or the arm state is not finite; not planning a move")
            return None
        with self.lock:
            if index is not None and len(self.bank):
                self.bank.cursor = int(index) % len(self.bank)
            entry = self.bank.take_highlighted(away_from=pose)  # not one at the drone's own view
        if entry is None:
            return None
        pd, bank = self.config.pd, self.config.bank
        path, clear = plan_move(
            pose,
            entry.pose,
            lambda poses: self.planner.clearance(poses, arm_q),
            bank.climb_height,
            self.config.search.workspace_max[2],
            pd.move_v_h,
            pd.move_v_v,
            margin=2.0 * self.config.cost.sigma,
            workspace=(self.config.search.workspace_min, self.config.search.workspace_max),
        )
        if not clear:
            self.refused = (entry, path)
            log.warning(
                "select: no clear path from %s to the alternate %s (the nearest passes too close to a "
                "plane or the arm); not flying, the alternate is dropped",
                np.round(pose, 2).tolist(),
                np.round(entry.pose, 2).tolist(),
            )
            return None
        # arrived once within the drone's own wobble (Delta-p) of the alternate, not 5 cm: a
        # drone that wobbles +-5 cm may never be within 5 cm long enough; the local step refines
        tolerance = max(0.05, 1.5 * float(np.linalg.norm(self.config.cost.dp)))
        self.transition = Transition(path, tolerance=tolerance, clear=clear)
        self._move_progress = (-1, (np.inf, 0), (np.inf, 0))
        return self.transition

    def best_alternate_cost(self, pose=None) -> float:
        """Cost of the best stored alternate (+inf when the bank is empty); with ``pose``,
        of the best one `select` would fly to from there (not at the drone's own view)."""
        with self.lock:
            for e in self.bank.entries:
                if pose is None or not self.bank.is_current_view(e, pose):
                    return e.cost
            return float("inf")
