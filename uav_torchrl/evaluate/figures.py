"""The evaluation's figures (PNG, matplotlib's Agg backend) beside REPORT.md.

Figure 7 (learning curves of the training runs), Table 1's rates as stacked bars, Figure 8
(the fixed scenario's paths), Figures 10-12 (hit rate per sweep point with its interval over
seeds and the paper's stated values) and the attacked hit rates. matplotlib is imported when
a figure is drawn, not with the module.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import uav_torchrl.evaluate.paper as paper
from uav_torchrl.evaluate.agents import HEURISTIC, PLANNER
from uav_torchrl.evaluate.world import eval_world
from uav_torchrl.pipeline.figures import plot_learning_curves

__all__ = ["write_figures"]

#: Table 1's bars: one colour per outcome, stacked in this order.
_OUTCOME_COLOURS = {"hit": "tab:green", "crash": "tab:red", "lost": "tab:gray"}


def write_figures(cfg, out_dir: Path, names, results, details, flights, training) -> dict[str, str]:
    """Draw every figure the evaluation has data for into ``out_dir``; return ``{key: file name}``
    for REPORT.md (``fig7``, ``table1``, ``fig8``, one per sweep, ``attacked``)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    figs: dict[str, str] = {}
    runs = {f"{n} s{s}": m["curve"] for n in names if n in training
            for s, m in sorted(training[n].items())}
    if runs:
        first = next(iter(next(iter(training.values())).values()))
        plot_learning_curves(runs, out_dir / "fig7_learning_curves.png",
                             window=int(cfg.table1.learning_window), stage_boundary=first["learning_episodes"])
        figs["fig7"] = "fig7_learning_curves.png"
    if results["table1"]:
        fig = Figure(figsize=(11, 4), layout="constrained")
        axes = fig.subplots(1, 2, sharey=True)
        for ax, stage in zip(axes, ("learning", "exploiting")):
            rows = [n for n in names if stage in results["table1"].get(n, {})]
            x = np.arange(len(rows))
            bottom = np.zeros(len(rows))
            for k, colour in _OUTCOME_COLOURS.items():
                v = np.array([100 * results["table1"][n][stage][k] for n in rows])
                ax.bar(x, v, bottom=bottom, color=colour, label=k)
                bottom += v
            ax.set_xticks(x, rows, rotation=30, ha="right")
            fresh = {HEURISTIC, PLANNER} & set(rows)
            ax.set_title(f"{stage} stage" + (" (controller, planner: fresh worlds)" if fresh else ""))
            ax.set_ylabel("% of episodes")
        axes[0].legend(loc="lower left")
        fig.savefig(out_dir / "table1_rates.png", dpi=110)
        figs["table1"] = "table1_rates.png"
    scen = flights.get("scenario:fixed", {})
    if scen:
        figs["fig8"] = _trajectory_figure(cfg, out_dir, names, scen)
    labels = {"density": "threat density", "moving": "moving-threat proportion",
              "noise": "motion noise sigma_x = sigma_y (m/s)"}
    for i, (name, data) in enumerate(results["sweeps"].items()):
        fig = Figure(figsize=(6.4, 4.4), layout="constrained")
        ax = fig.subplots()
        vals = np.asarray(data["values"])
        for n in data["hit"]:
            s = details["sweeps"][name][n]
            mean = np.array([100 * x["mean"] for x in s])
            lo = np.array([100 * x["lo"] for x in s])
            hi = np.array([100 * x["hi"] for x in s])
            style = ({"linestyle": "--", "color": "k"} if n == HEURISTIC else
                     {"linestyle": ":", "color": "0.3"} if n == PLANNER else {})
            (line,) = ax.plot(vals, mean, marker="o", label=n, **style)
            ax.fill_between(vals, lo, hi, alpha=0.2, color=line.get_color())
        for v, row in paper.SWEEP_TEXT.get(name, {}).items():
            for n, h in row.items():
                ax.plot(v, 100 * h, marker="*", ms=12, color="k", linestyle="none")
        ax.plot([], [], marker="*", ms=12, color="k", linestyle="none", label="paper (text)")
        ax.set_xlabel(labels[name])
        ax.set_ylabel("hit rate (%)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"Figure {10 + i}: hit rate vs {labels[name]} "
                     f"({cfg.sweeps.worlds} paired worlds per point)", fontsize=9)
        fname = f"fig{10 + ('density', 'moving', 'noise').index(name)}_{name}.png"
        fig.savefig(out_dir / fname, dpi=110)
        figs[name] = fname
    if results["attacked"]:
        fig = Figure(figsize=(6.4, 4.4), layout="constrained")
        ax = fig.subplots()
        for n, row in results["attacked"].items():
            xs = sorted(row, key=float)
            s = [details["attacked"][n][x] for x in xs]
            (line,) = ax.plot([float(x) for x in xs], [100 * row[x] for x in xs], marker="o", label=n)
            ax.fill_between([float(x) for x in xs], [100 * v["lo"] for v in s],
                            [100 * v["hi"] for v in s], alpha=0.2, color=line.get_color())
        ax.set_xlabel("attack sigma_s (normalised observation units)")
        ax.set_ylabel("hit rate (%)")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.savefig(out_dir / "attacked.png", dpi=110)
        figs["attacked"] = "attacked.png"
    return figs


def _trajectory_figure(cfg, out_dir: Path, names, scen) -> str:
    """Figure 8: each agent's path in the fixed world (lowest seed), coloured by speed, with the
    threats at each snapshot time and at the end."""
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    rows = [n for n in names if n in scen]
    cols = [f"{t:g}" for t in cfg.table2.snapshots_s] + ["end"]
    fig = Figure(figsize=(3.2 * len(cols) + 0.8, 3.9 * len(rows)), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(rows), len(cols)))
    world = eval_world(cfg)
    (x0, x1), (y0, y1) = world.x_range, world.y_range
    norm = Normalize(0.0, world.v_max)
    lc = None
    for i, n in enumerate(rows):
        seed = min(scen[n])
        r = scen[n][seed]
        pos, speed = np.asarray(r["position"]), np.asarray(r["speed"])
        for j, c in enumerate(cols):
            ax = axes[i, j]
            snap = r["snapshots"].get(c)
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="#f4f4f0", edgecolor="k"))
            if snap is None:  # the episode ended before this time
                ax.text(0, 0, "ended before", ha="center")
                end = len(pos) - 1
            else:
                end = snap["step"]
                for (cx, cy), rad in zip(snap["centres"], snap["radii"]):
                    ax.add_patch(Circle((cx, cy), rad, color="#888888", alpha=0.7))
            ax.add_patch(Circle(tuple(r["target"]), world.target_radius, color="tab:green", alpha=0.6))
            seg = np.stack((pos[:end], pos[1:end + 1]), 1)
            lc = LineCollection(seg, cmap="viridis", norm=norm, linewidths=2)
            lc.set_array(speed[1:end + 1])
            ax.add_collection(lc)
            ax.plot(*pos[end], marker="^", color="tab:blue")
            ax.set_xlim(x0 - 5, x1 + 5)
            ax.set_ylim(y0 - 5, y1 + 5)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=6)
            t = "end" if c == "end" else f"t = {c} s"
            title = f"{n} s{seed}: {t}"
            if c == "end":
                title += f"\n{r['outcome']}, {r['flight_time_s']:.1f} s, {r['path_length_m']:.1f} m"
            ax.set_title(title, fontsize=8)
    if lc is not None:
        fig.colorbar(lc, ax=axes[:, -1].tolist(), label="speed (m/s)", shrink=0.6)
    fig.savefig(out_dir / "fig8_trajectories.png", dpi=90)
    return "fig8_trajectories.png"
