"""The search-quality reference of `jaxview bench`."""

import re

import jax
import jax.numpy as jnp
import numpy as np

import jaxview as jv
from jaxview.bench import (
    alternate_objective,
    dense_reference,
    large_buffers,
    local_budget,
    step_op_counts,
    summary,
    term_costs,
    trace_kernels,
)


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
    # no buffer over XLA:CPU's sequential threshold: the step's kernels run on the calling thread
    assert counts["large_buffers"] == 0


def test_large_buffers_finds_arrays_over_the_threshold():
    """Top-level results over 512 bytes are found, with their size; fusion insides are not."""

    def text(n):
        return jax.jit(lambda x: jnp.sin(x) * 2.0).lower(jnp.zeros(n, jnp.float32)).compile().as_text()

    assert large_buffers(text(128)) == []  # 512 bytes: at the threshold
    found = large_buffers(text(200))
    assert found and found[0][0] == 800
    assert large_buffers(text(200), limit=1000) == []


def test_term_costs_time_the_terms_and_their_sum(panel_scene):
    planner = jv.ViewpointPlanner(panel_scene)
    q = np.asarray(panel_scene.q0)
    out = term_costs(planner, panel_scene.drone_start, q, batch=64, repeats=1, terms=("c1", "c7"))
    assert set(out) == {"c1", "c7", "all"}
    assert all(v["value_us"] > 0 and v["value_and_grad_us"] > 0 for v in out.values())


def test_trace_kernels_counts_the_kernels_of_a_call():
    """One elementwise fusion is one XLA:CPU kernel a call (the runtime's own events and the
    kernels' end markers are not counted); with a sort between elementwise work, the kernels
    are exactly the compiled HLO's top-level instructions (the sort runs as two thunks)."""
    x = jnp.linspace(0.0, 1.0, 4096)
    one = jax.jit(lambda x: x * 2.0 + 1.0)
    out = trace_kernels(lambda: one(x), calls=5, top=3)
    assert out["kernels_per_call"] == 1.0 and len(out["top"]) == 1
    several = jax.jit(lambda x: jnp.sort(jnp.sin(x) * 3.0)[::-1] + 1.0)
    hlo = several.lower(x).compile().as_text()
    entry = hlo[hlo.index("ENTRY") :]
    expected = set(re.findall(r"^\s*(?:ROOT )?%(\S+) = \S+ (?:fusion|sort)\(", entry, flags=re.M))
    out = trace_kernels(lambda: several(x), calls=5, top=10)
    assert len(expected) == 3 and {k["kernel"] for k in out["top"]} == expected
    assert out["kernels_per_call"] >= 3 and all(k["us_per_call"] >= 0 for k in out["top"])


def test_summary_puts_each_figure_beside_its_target():
    search = {n: {"p50_ms": float(n) / 10} for n in ("256", "1024", "4096")}
    results = {
        "local_step": {"p50_ms": 0.9, "p99_ms": 2.0},
        "global_search": search,
        "ratios": {"restarts_per_s_vs_scipy_at_1024": 900.0, "solves_per_s_vs_scipy_at_1024": 60.0},
        "cost_map_500": {"p50_ms": 1500.0},
        "search_quality": {"arms": {"q0": {"gap_pct_at_budget_ms": {"10": None, "30": 1.25, "100": 0.1}}}},
        "logging": {"task": "task1", "seconds": 5.0, "tick_ms_without": 2.5, "tick_ms_with": 4.0},
        "simulator": {"task": "task1", "duration_s": 27.0, "realtime_factor": 5.43},
    }
    rows = summary(results)
    assert rows["simulator, task1 (27 s, as jaxview sim)"] == "5.4x real time (target 5)"
    assert rows["simulator in the bench's process, task1 5 s"] == "4.0x real time (2.5x recording)"
    assert rows["global search 256 / 1024 / 4096"].startswith("26 / 102 / 410 ms")
    assert rows["cost map 500^2"] == "1.50 s (target 0.25)"
    assert rows["search gap at q0, 30 / 100 ms"] == "1.25 % / 0.10 %"
    assert "900x" in rows["restarts/s vs scipy at 1024"] and "60x" in rows["restarts/s vs scipy at 1024"]
