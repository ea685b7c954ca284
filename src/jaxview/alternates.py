"""The alternate-viewpoint bank and the transition to a selected alternate.

`AlternateBank` is the small stateful shell around the global search's
results (paper, "Alternate Viewpoint Generation and Selection"): merge
candidates within ``merge_radius`` (keep the cheaper, refresh its time stamp),
keep the ``keep`` best, expire entries older than ``expire_s`` (`BankParams`),
re-score against the current arm state, toggle
through them, select one. Selecting yields a `Transition`: climb to the
ceiling (the workspace's maximum height), fly above the chosen viewpoint,
descend (the arm is frozen meanwhile). The clock is injected so tests run on
a fake clock.

`distinct_best` is the jitted kernel that turns the global search's restart
results into the ``k`` best distinct candidates the bank merges.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxview.config import BankParams, Config
from jaxview.types import Alternates


def distinct_best(poses, costs, k: int, radius: float) -> Alternates:
    """The ``k`` cheapest of ``poses`` (M, 4) with ``costs`` (M,) at least ``radius``
    (m) apart (greedy suppression). Slots that cannot be filled hold cost +inf."""

    def pick(remaining, _):
        i = jnp.argmin(remaining)
        close = jnp.linalg.norm(poses[:, :3] - poses[i, :3], axis=1) < radius
        return jnp.where(close, jnp.inf, remaining), (poses[i], remaining[i])

    masked = jnp.where(jnp.isfinite(costs), costs, jnp.inf)
    _, (best_poses, best_costs) = jax.lax.scan(pick, masked, None, length=k)
    return Alternates(best_poses, best_costs)


@dataclasses.dataclass(eq=False)  # entries are compared by identity: a numpy pose has no truth value
class Entry:
    pose: np.ndarray  # (4,) x, y, z (m), yaw (rad)
    cost: float  # view + collision cost
    stamp: float  # s, clock time of the last refresh


@dataclasses.dataclass
class Transition:
    """Waypoints (M, 4) from the current pose to the selected alternate."""

    waypoints: np.ndarray
    index: int = 0
    tolerance: float = 0.05  # m, at the last waypoint (the alternate)
    corner: float = 0.15  # m, at the others: the drone rounds corners instead of stopping at each
    clear: bool = True  # the path was checked collision-free (False: no clear path was found)

    @property
    def target(self) -> np.ndarray:
        return self.waypoints[self.index]

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints) - 1 and self._reached_last

    _reached_last: bool = False

    def advance(self, drone: np.ndarray) -> np.ndarray:
        """Given the drone's pose, the waypoint to command now (a non-finite pose, a bad
        mocap sample, advances nothing: the same waypoint is held)."""
        if not np.isfinite(np.asarray(drone, float)[:3]).all():
            return self.waypoints[self.index]
        while True:
            last = self.index == len(self.waypoints) - 1
            if np.linalg.norm(np.asarray(drone)[:3] - self.waypoints[self.index, :3]) >= (
                self.tolerance if last else self.corner
            ):
                break
            if last:
                self._reached_last = True
                break
            self.index += 1
        return self.waypoints[self.index]


def transition_path(start: np.ndarray, goal: np.ndarray, ceiling: float) -> np.ndarray:
    """The paper's path: ascend to ``ceiling`` (m), move above the goal, descend.
    Yaw turns to the goal's yaw during the high traverse."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    up = np.array([start[0], start[1], ceiling, start[3]])
    over = np.array([goal[0], goal[1], ceiling, goal[3]])
    return np.stack([up, over, goal])


class AlternateBank:
    """Stored alternate viewpoints, best first."""

    def __init__(
        self,
        params: BankParams | Config | None = None,
        clock: Callable[[], float] = time.monotonic,
        ceiling: float | None = None,
    ):
        """``params``: a `BankParams` (or a `Config`, whose bank section and workspace
        ceiling are used); ``ceiling`` (m): the height of the transition's traverse."""
        if isinstance(params, Config):
            ceiling = params.search.workspace_max[2] if ceiling is None else ceiling
            params = params.bank
        self.params = params or BankParams()
        self.ceiling = Config().search.workspace_max[2] if ceiling is None else float(ceiling)
        self.clock = clock
        self.entries: list[Entry] = []
        self.cursor = 0

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def poses(self) -> np.ndarray:
        return np.array([e.pose for e in self.entries]).reshape(-1, 4)

    @property
    def costs(self) -> np.ndarray:
        return np.array([e.cost for e in self.entries])

    def update(self, poses, costs) -> None:
        """Merge new candidates (poses (K, 4), costs (K,)); non-finite ones are ignored."""
        now = self.clock()
        for pose, cost in zip(np.asarray(poses, float), np.asarray(costs, float), strict=False):
            if not (np.all(np.isfinite(pose)) and np.isfinite(cost)):
                continue
            self._merge(Entry(pose.copy(), float(cost), now))
        self._expire_and_rank(now)

    def _merge(self, new: Entry) -> None:
        for e in self.entries:
            if np.linalg.norm(e.pose[:3] - new.pose[:3]) < self.params.merge_radius:
                if new.cost < e.cost:
                    e.pose, e.cost = new.pose, new.cost
                e.stamp = new.stamp
                return
        self.entries.append(new)

    def _fresh(self, entry: Entry, now: float) -> bool:
        return now - entry.stamp <= self.params.expire_s

    def best_poses(self, n: int) -> np.ndarray:
        """The poses (S <= n, 4) of the ``n`` best entries not yet expired, best first."""
        now = self.clock()
        return np.array([e.pose for e in self.entries if self._fresh(e, now)][:n]).reshape(-1, 4)

    def _expire_and_rank(self, now: float) -> None:
        highlighted = self.highlighted
        self.entries = [e for e in self.entries if self._fresh(e, now)]
        self.entries.sort(key=lambda e: e.cost)
        del self.entries[self.params.keep :]
        self.cursor = self._index_of(highlighted)

    def _index_of(self, entry: Entry | None) -> int:
        for i, e in enumerate(self.entries):
            if e is entry:
                return i
        return 0

    def expire(self) -> None:
        self._expire_and_rank(self.clock())

    def rescore(self, cost_fn: Callable[[np.ndarray], float]) -> None:
        """Recompute every stored cost (e.g. against the arm's new state) and re-rank."""
        entries = list(self.entries)
        self.set_costs(entries, [cost_fn(e.pose) for e in entries])

    def set_costs(self, entries: list[Entry], costs) -> None:
        """New costs for entries scored elsewhere (entries no longer stored are
        skipped), then re-rank."""
        for e, c in zip(entries, costs, strict=True):
            if any(e is s for s in self.entries):
                e.cost = float(c)
        self._expire_and_rank(self.clock())

    @property
    def highlighted(self) -> Entry | None:
        return self.entries[self.cursor] if self.entries else None

    def toggle(self, step: int = 1) -> Entry | None:
        """Move the highlight to the next (step=+1) or previous (-1) alternate."""
        if not self.entries:
            return None
        self.cursor = (self.cursor + step) % len(self.entries)
        return self.highlighted

    def select(self, drone) -> Transition | None:
        """Choose the highlighted alternate (skipping any at the drone's own view, see
        `take_highlighted`): remove it from the bank and return the transition from
        ``drone`` to it (None if no alternate is left)."""
        entry = self.take_highlighted(away_from=drone)
        return None if entry is None else Transition(transition_path(drone, entry.pose, self.ceiling))

    def take_highlighted(self, away_from=None) -> Entry | None:
        """Remove the highlighted alternate from the bank and return it (None if empty).

        With ``away_from`` (a pose, m): an entry closer than ``merge_radius`` to it is the
        view the drone already has (the bank's own rule for "the same viewpoint"), not an
        alternate; it is skipped (and kept) and the next one after the highlight is taken.
        None if every entry is that close."""
        n = len(self.entries)
        for k in range(n):
            entry = self.entries[(self.cursor + k) % n]
            if away_from is not None and self.is_current_view(entry, away_from):
                continue
            self.entries.remove(entry)
            self.cursor = 0
            return entry
        return None

    def is_current_view(self, entry: Entry, drone) -> bool:
        """True when ``entry`` lies within ``merge_radius`` (m) of the ``drone`` pose."""
        return bool(np.linalg.norm(entry.pose[:3] - np.asarray(drone, float)[:3]) < self.params.merge_radius)
