"""Learning curves like the paper's Figure 7 (hit rate and average reward per 500 episodes)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

__all__ = ["rolling_rate", "block_mean", "plot_learning_curves", "plot_eval_curve"]


def rolling_rate(outcomes: Sequence[str], value: str, window: int) -> np.ndarray:
    """Fraction of ``outcomes == value`` over the latest ``window`` episodes, per episode."""
    x = np.asarray([o == value for o in outcomes], dtype=float)
    if x.size == 0:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    idx = np.arange(1, x.size + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def block_mean(values: Sequence[float], block: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``values`` over consecutive blocks of ``block`` episodes: (block end, mean)."""
    v = np.asarray(values, dtype=float)
    n = int(np.ceil(v.size / block)) if v.size else 0
    ends = np.minimum((np.arange(n) + 1) * block, v.size)
    means = np.array([v[i * block:ends[i]].mean() for i in range(n)])
    return ends, means


def plot_learning_curves(runs: Mapping[str, Mapping[str, Sequence]], path: Path, *,
                         window: int = 500, stage_boundary: int | None = None):
    """Figure 7 (a) hit rate over the latest ``window`` episodes, (b) average reward per
    ``window`` episodes, one line per run. ``runs[name] = {"outcome": [...], "ret": [...]}``.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    ax_hit, ax_ret = fig.subplots(1, 2)
    for name, data in runs.items():
        hit = rolling_rate(data["outcome"], "hit", window)
        ax_hit.plot(np.arange(1, hit.size + 1), 100 * hit, label=name)
        ends, means = block_mean(data["ret"], window)
        ax_ret.plot(ends, means, marker="o", label=name)
    for ax in (ax_hit, ax_ret):
        if stage_boundary is not None:
            ax.axvline(stage_boundary, color="k", linestyle=":", linewidth=1)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
        ax.legend()
    ax_hit.set_ylabel(f"hit rate over latest {window} episodes (%)")
    ax_hit.set_title("(a) hit rate")
    ax_ret.set_ylabel(f"average episode return per {window} episodes")
    ax_ret.set_title("(b) average reward")
    fig.savefig(path, dpi=110)
    return fig


def plot_eval_curve(rows: list, path: Path, *, title: str = "") -> None:
    """Validation hit rate, clean and disturbed, against wall seconds and against frames (the
    :class:`~uav_torchrl.pipeline.evaluator.EvalRow` s of a run's ``eval.csv``)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.2), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for ax, x_key, label in ((axes[0], "wall_s", "wall-clock seconds since the start"),
                             (axes[1], "frames", "collected frames")):
        x = [getattr(r, x_key) for r in rows]
        ax.plot(x, [100 * r.clean_hit for r in rows], marker="o", ms=3, label="clean")
        ax.plot(x, [100 * r.disturbed_hit for r in rows], marker="s", ms=3,
                label="disturbed (10 / 10 / 5)")
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    axes[0].set_ylabel("validation hit rate (%)")
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=110)
