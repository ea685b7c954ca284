"""The alternate-viewpoint bank on a fake clock."""

import numpy as np

import jaxview as jv
from jaxview.alternates import AlternateBank, transition_path


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_merge_keep_best_expire_toggle_select():
    clock = FakeClock()
    bank = AlternateBank(jv.Config(), clock)
    bank.update([[0, 0, 1, 0], [1, 0, 1, 0]], [3.0, 1.0])
    assert len(bank) == 2 and bank.costs.tolist() == [1.0, 3.0]
    clock.t = 1.0
    bank.update([[0.1, 0, 1, 0.5]], [2.0])  # within 0.2 m of the first: cheaper, replaces it
    assert len(bank) == 2 and bank.costs.tolist() == [1.0, 2.0]
    np.testing.assert_allclose(bank.poses[1], [0.1, 0, 1, 0.5])
    clock.t = 2.0
    bank.update([[0.05, 0.0, 1.0, 0.0]], [9.0])  # dearer: keeps the stored one, refreshes its stamp
    assert bank.costs.tolist() == [1.0, 2.0]
    clock.t = 6.5  # entry at (1, 0, 1) was stamped at t=0: expired; the other was refreshed at t=2
    bank.expire()
    assert len(bank) == 1 and bank.costs.tolist() == [2.0]
    bank.update([[k, 1.0, 1.0, 0.0] for k in range(8)], [float(k) for k in range(8)])
    assert len(bank) == 5 and bank.costs.tolist() == [0.0, 1.0, 2.0, 2.0, 3.0]
    assert bank.highlighted.pose[0] == 0.1  # the highlight stays on the same entry across re-ranking
    assert bank.toggle(-1).cost == 1.0 and bank.toggle(-1).cost == 0.0 and bank.toggle(-1).cost == 3.0
    bank.toggle(+1)
    tr = bank.select([0, 0, 0.5, 0])
    assert len(bank) == 4 and tr.waypoints.shape == (3, 4)
    np.testing.assert_allclose(tr.waypoints[-1], [0.0, 1.0, 1.0, 0.0])  # wrapped round to the best
    chosen = bank.toggle(+1)  # not the first entry: selecting it removes it by identity (a numpy pose has no ==)
    assert chosen is not bank.entries[0]
    tr = bank.select([0, 0, 0.5, 0])
    assert len(bank) == 3 and all(e is not chosen for e in bank.entries)
    np.testing.assert_allclose(tr.waypoints[-1], chosen.pose)


def test_rescore_and_ignore_non_finite():
    bank = AlternateBank(jv.Config(), FakeClock())
    bank.update([[0, 0, 1, 0], [1, 1, 1, 0], [np.nan, 0, 0, 0]], [1.0, 2.0, 0.0])
    assert len(bank) == 2
    bank.rescore(lambda pose: 10.0 - pose[0])
    assert bank.costs.tolist() == [9.0, 10.0]


def test_transition_climbs_traverses_descends_and_reports_done():
    path = transition_path([0, 0, 0.5, 0], [1, 1, 0.8, 1.0], ceiling=2.0)
    np.testing.assert_allclose(path, [[0, 0, 2, 0], [1, 1, 2, 1], [1, 1, 0.8, 1]])
    bank = AlternateBank(jv.Config(), FakeClock())
    bank.update([[1, 1, 0.8, 1.0]], [0.5])
    tr = bank.select([0, 0, 0.5, 0])
    assert not tr.done
    np.testing.assert_allclose(tr.advance(np.array([0, 0, 0.5, 0])), [0, 0, 2, 0])
    np.testing.assert_allclose(tr.advance(np.array([0, 0, 1.99, 0])), [1, 1, 2, 1])
    tr.advance(np.array([1, 1, 2.0, 1]))
    assert not tr.done
    tr.advance(np.array([1, 1, 0.81, 1]))
    assert tr.done
    assert AlternateBank(jv.Config(), FakeClock()).select([0, 0, 1, 0]) is None


def test_select_skips_the_view_the_drone_already_has():
    """An entry within merge_radius of the drone is its current view: a move there would end
    at once. It is skipped (and kept), the next entry after the highlight is taken."""
    bank = AlternateBank(jv.Config(), FakeClock())
    bank.update([[0.1, 0.0, 1.0, 0.0], [1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 1.0, 0.0]], [1.0, 2.0, 3.0])
    drone = [0.0, 0.0, 1.05, 0.3]  # 0.11 m from the best entry (merge_radius 0.2 m)
    tr = bank.select(drone)
    np.testing.assert_allclose(tr.waypoints[-1], [1.0, 0.0, 1.0, 0.0])
    assert len(bank) == 2 and bank.costs.tolist() == [1.0, 3.0]  # the near one stays for later
    bank.toggle(+1)  # highlight the far one: taken directly
    np.testing.assert_allclose(bank.select(drone).waypoints[-1], [0.0, 1.0, 1.0, 0.0])
    assert bank.select(drone) is None and len(bank) == 1  # only the current view is left
    assert bank.select([2.0, 0.0, 1.0, 0.0]) is not None  # from elsewhere it is an alternate
    # the skip wraps round: the highlight on the last entry, which is the drone's view, takes the first
    bank.update([[1.0, 0.0, 1.0, 0.0], [0.0, 1.0, 1.0, 0.0], [3.0, 0.0, 1.0, 0.0]], [1.0, 2.0, 3.0])
    bank.toggle(-1)
    assert bank.highlighted.pose[0] == 3.0
    np.testing.assert_allclose(bank.select([3.05, 0.0, 1.0, 0.0]).waypoints[-1], [1.0, 0.0, 1.0, 0.0])
