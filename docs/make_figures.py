"""Regenerates the PNGs in docs/ (about a minute on 2 cores): the paper's cost-map figure, the
per-term maps, and the operator's layout drawn with matplotlib from a `jaxview sim` run.

    jaxview sim --out out/sim --force        # the main job (its run.rrd and trajectory.npz)
    python docs/make_figures.py out/sim      # -> docs/cost_map.png, docs/cost_terms.png, docs/rerun_layout.png
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import jax
import numpy as np

import jaxview as jv
from jaxview.viz import figures as F

DOCS = Path(__file__).resolve().parent


def main(run_dir: str = "out/sim", t: float = 12.0, resolution: int = 300) -> None:
    scene = jv.load_scene("panel_workspace")
    planner = jv.ViewpointPlanner(scene)
    q = np.asarray(scene.q0)
    drone = np.asarray(scene.drone_start)
    local_min = F.local_minimum(planner, drone, q)
    alts = planner.search(jax.random.PRNGKey(0), local_min, q)
    fig, _, _ = F.cost_map_figure(planner, q, drone=drone, local_min=local_min, alternates=alts, resolution=resolution)
    fig.savefig(DOCS / "cost_map.png", dpi=110, bbox_inches="tight")
    maps = F.term_maps(planner, q, resolution=resolution // 2)
    F.term_maps_figure(planner, maps, title="weighted terms at EE height").savefig(
        DOCS / "cost_terms.png", dpi=80, bbox_inches="tight"
    )
    fig = F.operator_figure(run_dir, scene, planner.config.cost, t=t)
    fig.suptitle(
        "The operator's layout (jaxview.viz.operator_blueprint) drawn with matplotlib from out/sim/run.rrd "
        f"and trajectory.npz, t = {t:.0f} s"
    )
    fig.savefig(DOCS / "rerun_layout.png", dpi=80)
    print("wrote", *(DOCS / n for n in ("cost_map.png", "cost_terms.png", "rerun_layout.png")))


if __name__ == "__main__":
    main(*sys.argv[1:2])
