"""rerun logging: the operator's views of a run, live, saved and replayed.

A shell: it only reads arrays (and, in simulation, renders the MuJoCo world's cameras).

    rec = viz.recording("run.rrd", spawn=True, connect="9876", blueprint=viz.operator_blueprint())
    logger = viz.RunLogger(rec, planner, renderer=viz.CameraRenderer(world.model))  # or renderer=None
    logger.tick(viz.TickSample(t, drone, command, keypoints, ...))                 # every loop tick
    stats = logger.close()                                                           # drain and flush

Entity paths are in `jaxview.viz.paths`, the layout in `jaxview.viz.blueprint`, the figures for
notebooks and docs in `jaxview.viz.figures` (matplotlib).
"""

from __future__ import annotations

import rerun as rr

from jaxview.viz import paths
from jaxview.viz.blueprint import TIMELINE, mapping_blueprint, operator_blueprint
from jaxview.viz.log import (
    log_alternates,
    log_arm,
    log_command,
    log_cost_map,
    log_cost_plane,
    log_drone,
    log_image,
    log_pinhole,
    log_planes_cloud,
    log_scene,
    log_styles,
    log_tick,
    log_transition,
    log_viewing_hull,
)
from jaxview.viz.logger import LogRates, RunLogger, TickSample, pilot_sample, sim_logger
from jaxview.viz.render import CameraRenderer
from jaxview.viz.stream import close, grpc_url, recording

__all__ = [
    "TIMELINE",
    "CameraRenderer",
    "LogRates",
    "RunLogger",
    "TickSample",
    "close",
    "grpc_url",
    "log_alternates",
    "log_arm",
    "log_command",
    "log_cost_map",
    "log_cost_plane",
    "log_drone",
    "log_image",
    "log_pinhole",
    "log_planes_cloud",
    "log_scene",
    "log_styles",
    "log_tick",
    "log_transition",
    "log_viewing_hull",
    "mapping_blueprint",
    "operator_blueprint",
    "paths",
    "pilot_sample",
    "recording",
    "rr",
    "sim_logger",
]
