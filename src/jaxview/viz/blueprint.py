"""Viewer layouts: the operator's interface of the paper, and the mapping view.

`operator_blueprint` (top: the drone camera, large, beside the end-effector view; bottom: the
3-D overview with the alternates, the cost plots and the cost map) is saved with every
recording of `jaxview sim` and serves the hardware run too (same entity paths, see
`jaxview.viz.paths`).
"""

from __future__ import annotations

import rerun.blueprint as rrb

from jaxview.viz import paths as P

TIMELINE = "sim_time"  # the simulator's timeline (s); the hardware run passes its own


def ee_view(ee_camera: bool) -> rrb.View:
    """The end effector's view: the arm's own camera if it has one, else a 3-D view whose eye
    follows the end effector."""
    if ee_camera:
        return rrb.Spatial2DView(name="end-effector camera", origin=P.EE_CAMERA)
    return rrb.Spatial3DView(
        name="end effector",
        origin="/",
        contents=["world/**", f"{P.DRONE}/**", f"- {P.COST_PLANE}"],
        eye_controls=rrb.EyeControls3D(tracking_entity=P.EE),
    )


def operator_blueprint(ee_camera: bool = False, timeline: str = TIMELINE) -> rrb.Blueprint:
    """The paper's interface: drone view, end-effector view, 3-D overview, cost plots and map."""
    drone = rrb.Spatial2DView(name="drone camera", origin=P.DRONE_CAMERA)
    overview = rrb.Spatial3DView(name="overview", origin="/", contents=["world/**", f"{P.DRONE}/**", "ee/**"])
    legend = rrb.PlotLegend(corner=rrb.Corner2D.LeftTop)
    costs = rrb.TimeSeriesView(
        name="cost terms (weighted)", origin="/", contents=[f"{P.COST}/**", P.VIEW_COST], plot_legend=legend
    )
    flags = rrb.TimeSeriesView(
        name="visibility", origin="/", contents=[f"{P.METRICS}/**", f"- {P.VIEW_COST}"], plot_legend=legend
    )
    cost_map = rrb.Spatial2DView(name="cost map at EE height (log)", origin=P.COST_MAP)
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(drone, ee_view(ee_camera), column_shares=[3, 2]),
            rrb.Horizontal(overview, rrb.Vertical(costs, flags), cost_map, column_shares=[4, 4, 2]),
            row_shares=[1, 1],
        ),
        rrb.TimePanel(timeline=timeline),
        collapse_panels=False,
    )


def mapping_blueprint() -> rrb.Blueprint:
    """The point cloud coloured by plane, with the fitted rectangles."""
    return rrb.Blueprint(rrb.Spatial3DView(name="cloud -> planes", origin="/", contents=["map/**"]))
