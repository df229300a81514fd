"""The task's ceiling in the report: per condition, the planner against the best learner.

The planner (:mod:`uav_torchrl.planners`) knows the world; its hit rate on the same paired
worlds says how much of each condition can be solved at all, and the gap to the best learner
(the agent with the highest mean hit rate over its seeds, the controller and the planner left
out) says how far learning is from it; the robust recipe's agent (``robust``, one policy for
every condition) is named beside it. :func:`ceiling_rows` builds ``results["ceiling"]``,
:func:`ceiling_markdown` its REPORT.md section and :func:`ceiling_figure` its figure.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from uav_torchrl.evaluate.agents import HEURISTIC, PLANNER

__all__ = ["ROBUST", "ceiling_rows", "ceiling_markdown", "ceiling_figure"]

#: The agent the section names beside the best learner: the robust recipe's one policy for
#: every condition (``conf/experiment/robust.yaml``).
ROBUST = "robust"


def _label(key: str) -> str:
    kind, point = key.split(":", 1)
    if kind == "fresh":
        return "disturbed" if point == "exploiting" else "clean"
    return point


def ceiling_rows(flights: dict) -> list[dict]:
    """One row per flown condition (fresh clean and disturbed, every sweep point) that the
    planner flew: its hit rate, the best learner's and the gap in points (planner - learner),
    and the same for :data:`ROBUST` where it flew (else ``None``)."""
    rows = []
    keys = [k for k in flights if k.startswith(("fresh:", "sweep:")) and PLANNER in flights[k]]
    keys.sort(key=lambda k: (not k.startswith("fresh:"), k != "fresh:exploiting"))
    for key in keys:
        per_agent = {n: float(np.mean([r["hit"] for r in seeds.values()]))
                     for n, seeds in flights[key].items()}
        learners = {n: v for n, v in per_agent.items() if n not in (HEURISTIC, PLANNER)}
        best = max(learners, key=learners.get) if learners else None
        rows.append({"condition": _label(key), "unit": key, "planner": per_agent[PLANNER],
                     "best_learner": best, "best": learners.get(best),
                     "gap_points": (100 * (per_agent[PLANNER] - learners[best])
                                    if best is not None else None),
                     "heuristic": per_agent.get(HEURISTIC), "robust": per_agent.get(ROBUST),
                     "robust_gap_points": (100 * (per_agent[PLANNER] - per_agent[ROBUST])
                                           if ROBUST in per_agent else None)})
    return rows


def ceiling_markdown(rows: list[dict], planner: dict) -> list[str]:
    """The REPORT.md section of :func:`ceiling_rows` (``planner``: its settings)."""
    if not rows:
        return []
    steps = planner["samples"] * planner["horizon"] * planner.get("iterations", 1)
    pct = lambda v: "" if v is None else f"{100 * v:.1f}"  # noqa: E731
    out = ["## The ceiling: a planner that knows the world (not in the paper)\n",
           "The row `planner` is `uav_torchrl.planners.MPPIPlanner`: model-predictive control "
           "on copies of the true world state (UAV, target, threats with their velocities), "
           "rolled out with the env's own transition; it does not know the future "
           f"disturbance draws. Compute per decision: {planner['samples']} sampled sequences x "
           f"{planner['horizon']} steps = {steps} world steps (cost-to-go "
           f"`{planner.get('cost_to_go', 'euclidean')}`); how its hit rate moves with more "
           "compute, and its milliseconds per decision, are in `planner/compute.md` "
           "(validation worlds). It reads the state, not the observation, so the attacked "
           "evaluation has no planner row.\n",
           f"| condition | planner hit % | best learner | its hit % | gap (points) | {ROBUST} hit % "
           f"| {ROBUST} gap (points) | controller hit % |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    points = lambda v: "" if v is None else f"{v:+.1f}"  # noqa: E731
    for r in rows:
        out.append(f"| {r['condition']} | {pct(r['planner'])} | {r['best_learner'] or ''} | "
                   f"{pct(r['best'])} | {points(r['gap_points'])} | {pct(r['robust'])} | "
                   f"{points(r['robust_gap_points'])} | {pct(r['heuristic'])} |")
    out.append("")
    gaps = [r["robust_gap_points"] for r in rows if r["robust_gap_points"] is not None]
    if gaps:
        close = sum(round(g, 1) <= 2.0 for g in gaps)  # as the table shows them
        out.append(f"The gap is the planner's hit rate minus the agent's, in points (mean over "
                   f"seeds). `{ROBUST}` is within 2 points of the planner (or above it) in {close} "
                   f"of {len(gaps)} conditions; its largest gap is {max(gaps):+.1f} points.\n")
    return out


def ceiling_figure(rows: list[dict], path: Path) -> str | None:
    """Bars per condition: the planner, the best learner, the controller; returns the file name."""
    if not rows:
        return None
    fig = Figure(figsize=(max(6.4, 0.55 * len(rows) + 2), 4.4), layout="constrained")
    ax = fig.subplots()
    x = np.arange(len(rows))
    for i, (key, label, colour) in enumerate((("planner", "planner", "0.2"),
                                              ("best", "best learner", "tab:blue"),
                                              ("heuristic", "controller", "tab:orange"))):
        v = [100 * r[key] if r[key] is not None else np.nan for r in rows]
        ax.bar(x + (i - 1) * 0.27, v, width=0.27, label=label, color=colour)
    ax.set_xticks(x, [r["condition"] for r in rows], rotation=40, ha="right")
    ax.set_ylabel("hit % (paired worlds)")
    ax.set_ylim(0, 100)
    ax.legend(loc="lower left")
    fig.savefig(path, dpi=110)
    return path.name
