"""`jaxview evaluate`: the three tasks x seeds, with and without uncertainty.

Writes results.json, results.md (a table), config.yaml (the config the arms were made
from) and plots: trajectories seen from above and the view cost over time, like the
paper's results figure.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from jaxview.config import PAPER_OVERRIDES, SIM_ITERS, SIM_OPTIMISED, SIM_RESTARTS, Config
from jaxview.sim.judge import OCCLUDED_BELOW
from jaxview.sim.loop import run_sim
from jaxview.sim.tasks import load_task

TASKS = ("task1", "task2", "task3")


OBJECTIVES = ("jaxview", "paper")


def objectives_config(objectives: str, base: Config | None = None) -> Config:
    """The configuration of an ablation arm, made from ``base`` (default: the built-in
    constants): ours is ``base`` with ``cost.objectives`` "jaxview" (its other values, w7
    included, as given); the paper's is ``base`` with `PAPER_OVERRIDES` (the paper's
    formulation, Table I w7, the hull ending at joint 7) over them, as `jaxview sim
    --objectives paper` applies them."""
    base = Config() if base is None else base
    if objectives == "paper":
        return base.replace(cost=dataclasses.replace(base.cost, **PAPER_OVERRIDES))
    return base.replace(objectives="jaxview")


def evaluate(
    task_dir: Path,
    out: Path,
    seeds: int = 10,
    restarts: int = SIM_RESTARTS,
    progress: bool = True,
    ablation_seeds: int | None = None,
    optimised: int = SIM_OPTIMISED,
    iters: int = SIM_ITERS,
    config: Config | None = None,
) -> dict:
    """Each task x (our objectives, the paper's) x (with, without Delta-p) x seeds.

    ``ablation_seeds`` (default ``seeds``; 0 skips them) is the seed count of the
    ablation arms: ours without Delta-p and the paper's with and without. ``config``
    (default: the built-in constants) is what every arm flies, its objectives set per arm
    (`objectives_config`); it is written to ``config.yaml`` beside the results. Run
    directories are ``{task}-{dp|nodp}-{seed}`` for ours and
    ``{task}-paper-{dp|nodp}-{seed}`` for the paper's."""
    tasks = {name: load_task(task_dir / f"{name}.yaml") for name in TASKS}  # every file checked before any run
    config = Config() if config is None else config
    arms = {objectives: objectives_config(objectives, config) for objectives in OBJECTIVES}
    out.mkdir(parents=True, exist_ok=True)
    config.dump_yaml(out / "config.yaml")
    n_ablation = seeds if ablation_seeds is None else ablation_seeds
    rows = []
    for name, task in tasks.items():
        for objectives in OBJECTIVES:
            for uncertainty in (True, False):
                n_seeds = seeds if (objectives == "jaxview" and uncertainty) else n_ablation
                for seed in range(n_seeds):
                    prefix = name if objectives == "jaxview" else f"{name}-paper"
                    run_dir = out / f"{prefix}-{'dp' if uncertainty else 'nodp'}-{seed}"
                    m = run_sim(
                        task,
                        run_dir,
                        seed=seed,
                        uncertainty=uncertainty,
                        restarts=restarts,
                        optimised=optimised,
                        iters=iters,
                        progress=progress,
                        record=(seed == 0),
                        config=arms[objectives],
                    )
                    rows.append(m)
    summary = summarise_rows(rows)
    (out / "results.json").write_text(json.dumps({"runs": rows, "summary": summary}, indent=2))
    (out / "results.md").write_text(markdown_table(summary))
    plot(out, seeds)
    return summary


def summarise_rows(rows: list[dict]) -> list[dict]:
    out = []
    for name in TASKS:
        for objectives in OBJECTIVES:
            for unc in (True, False):
                sel = [
                    r
                    for r in rows
                    if r["task"] == name and r["uncertainty"] == unc and r.get("objectives", "jaxview") == objectives
                ]
                if sel:
                    out.append(summarise_runs(name, objectives, unc, sel))
    return out


def summarise_runs(name: str, objectives: str, unc: bool, sel: list[dict]) -> dict:
    """One row of the table: the mean (medians, sums where named) over a set of runs."""
    return {
        "task": name,
        "objectives": objectives,
        "uncertainty": unc,
        "runs": len(sel),
        "duration_s": float(np.mean([r["duration_s"] for r in sel])),
        "camera_occluded_pct": float(np.mean([r["camera_occluded_pct"] for r in sel])),
        "camera_occluded_worst_pct": float(np.max([r["camera_occluded_pct"] for r in sel])),
        "camera_occluded_run_pct": float(np.mean([r["camera_occluded_run_pct"] for r in sel])),
        "fingertips_seen_pct": float(np.mean([r["fingertips_seen_pct"] for r in sel])),
        "ray_occluded_pct": float(100 * np.mean([r["occluded_s"] / r["duration_s"] for r in sel])),
        "transition_pct": float(np.mean([r["transition_pct"] for r in sel])),
        "transition_worst_pct": float(np.max([r["transition_pct"] for r in sel])),
        "move_s_median": float(np.median([r["move_s_median"] for r in sel if r["alternates_selected"]] or [0.0])),
        "render_ms_p50": float(np.median([r["render_ms"]["p50"] for r in sel])),
        "occlusion_events": float(np.mean([r["occlusion_events"] for r in sel])),
        "collisions": int(np.sum([r["collisions"] for r in sel])),
        "runs_with_collision": int(np.sum([r["collisions"] > 0 for r in sel])),
        "min_clearance_m": float(np.min([r["min_clearance_m"] for r in sel])),
        "mean_view_cost": float(np.mean([r["mean_view_cost"] for r in sel])),
        "alternates_selected": float(np.mean([r["alternates_selected"] for r in sel])),
        "realtime_factor": float(np.mean([r["realtime_factor"] for r in sel])),
    }


def markdown_table(summary: list[dict]) -> str:
    """The summary as a Markdown table (camera-judged columns first)."""
    cols = [
        "task",
        "objectives",
        "uncertainty",
        "runs",
        "duration_s",
        "camera_occluded_pct",
        "camera_occluded_worst_pct",
        "camera_occluded_run_pct",
        "fingertips_seen_pct",
        "ray_occluded_pct",
        "occlusion_events",
        "collisions",
        "runs_with_collision",
        "min_clearance_m",
        "alternates_selected",
        "transition_pct",
        "transition_worst_pct",
        "move_s_median",
        "realtime_factor",
        "render_ms_p50",
    ]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in summary:
        lines.append("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def plot(out: Path, seeds: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(TASKS), figsize=(5 * len(TASKS), 8))
    for j, name in enumerate(TASKS):
        path = out / f"{name}-dp-0" / "trajectory.npz"
        if not path.exists():
            continue
        a = np.load(path)
        ax = axes[0, j]
        moving = a["mode"] == 1
        ax.plot(a["drone"][~moving, 0], a["drone"][~moving, 1], ".", ms=1, label="tracking")
        ax.plot(a["drone"][moving, 0], a["drone"][moving, 1], ".", ms=1, color="0.6", label="to alternate")
        ax.plot(a["ee"][:, 0], a["ee"][:, 1], "g-", lw=1, label="end effector")
        ax.set(title=f"{name} (seed 0) from above", xlabel="x (m)", ylabel="y (m)", aspect="equal")
        ax.legend(loc="best", fontsize=7)
        ax = axes[1, j]
        ax.semilogy(a["t"], np.maximum(a["view_cost"], 1e-4))
        occl = (a["gripper_fraction"] < OCCLUDED_BELOW) & (a["mode"] == 0)  # camera-judged
        ax.fill_between(a["t"], 1e-4, 1e4, where=occl, color="r", alpha=0.2, label="occluded")
        ax.set(xlabel="t (s)", ylabel="view + collision cost", ylim=(1e-3, 1e4))
        ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "results.png", dpi=110)
