"""The search-quality reference of `jaxview bench`."""

import numpy as np

import jaxview as jv
from jaxview.bench import alternate_objective, dense_reference, local_budget, step_op_counts


def test_dense_reference_is_at_most_the_grid_minimum_and_reachable(panel_scene):
    planner = jv.ViewpointPlanner(panel_scene)
    q, drone = np.asarray(panel_scene.q0), np.asarray(panel_scene.drone_start, float)
    ref = dense_reference(planner, drone, q, resolution=10, refine=3)
    assert ref["reference"] <= ref["grid_min"] <= ref["grid_median"]
    assert ref["grid_points"] == 1000 and len(ref["spacing_m"]) == 3
    # the objective is the view cost plus w9 c9 of the distance from the drone
    pose = np.array([[drone[0] + 1.0, drone[1], drone[2], 0.0]])
    cost = planner.config.cost
    np.testing.assert_allclose(
        alternate_objective(planner, drone, pose, np.array([2.0])), 2.0 + cost.w9 / (cost.eps + 1.0)
    )


def test_local_budget_measures_the_gap_to_the_long_solve(panel_scene):
    """The reference budget's own gap is zero (same ticks, same start); a smaller one is
    measured, not zero by construction, and every budget is timed."""
    out = local_budget(panel_scene, budgets=(1, 12), ticks=6, reference_iters=12)
    assert set(out) == {"1", "12"} and all(v["n"] == 6 and v["p50_ms"] > 0 for v in out.values())
    assert out["12"]["gap_mm_p99"] == 0.0 and out["12"]["excess_p99"] == 0.0
    assert out["1"]["gap_mm_p99"] > 0.0


def test_step_op_counts_profile_the_compiled_loop(panel_scene):
    """The solver's loop body is the largest while body of the step, with hundreds of kernels."""
    planner = jv.ViewpointPlanner(panel_scene)
    counts = step_op_counts(planner, panel_scene.drone_start, np.asarray(panel_scene.q0))
    assert counts["loop_body_ops"] > counts["loop_body_fusions"] > 50
    assert counts["entry_ops"] > counts["entry_fusions"] > 0
