"""Statistics of Table 3 and the intervals over seeds, from libraries only.

- Friedman tests as the paper runs them (Section 5): the blocks are the sweep points, the
  treatments the agents, the data each agent's hit rate per point (mean over its seeds).
  ``scipy.stats.friedmanchisquare`` for three or more agents; it refuses two, so pairs use
  ``pingouin.friedman`` (the same statistic, Q = 12/(n k (k+1)) sum R_j^2 - 3 n (k+1), with the
  tie correction, chi-square with k - 1 degrees of freedom).
- Post-hoc: ``scikit_posthocs.posthoc_nemenyi_friedman`` on the same blocks.
- Intervals over seeds: rliable's stratified bootstrap of the interquartile mean (IQM),
  ``rliable.library.get_interval_estimates`` with ``rliable.metrics.aggregate_iqm``.
"""

from __future__ import annotations

import logging
import math
import warnings
from typing import Mapping, Sequence

import numpy as np

__all__ = ["friedman_p", "nemenyi", "iqm_interval", "min_friedman_p"]


def _matrix(rates: Mapping[str, Sequence[float]], agents: Sequence[str]) -> np.ndarray:
    """``[n_points, k]`` of the agents' rates; raises naming a missing agent or a length mismatch."""
    missing = [a for a in agents if a not in rates]
    if missing:
        raise KeyError(f"no sweep results for {missing}")
    cols = [np.asarray(rates[a], dtype=float) for a in agents]
    if len({c.size for c in cols}) != 1:
        raise ValueError(f"agents {list(agents)} have different numbers of sweep points: "
                         f"{[c.size for c in cols]}")
    return np.stack(cols, axis=1)


def friedman_p(rates: Mapping[str, Sequence[float]], agents: Sequence[str]) -> float:
    """p-value of the Friedman test of ``agents`` (>= 2) over the sweep points (blocks).

    ``nan`` when every block is a tie (the statistic is undefined).
    """
    if len(agents) < 2:
        raise ValueError(f"agents={list(agents)!r}: a Friedman test compares at least two")
    x = _matrix(rates, agents)
    if np.all(x == x[:, :1]):
        return float("nan")
    if len(agents) >= 3:
        from scipy.stats import friedmanchisquare

        return float(friedmanchisquare(*x.T).pvalue)
    import pandas as pd
    import pingouin

    n = x.shape[0]
    df = pd.DataFrame({"block": np.tile(np.arange(n), 2), "agent": np.repeat(list(agents), n),
                       "rate": x.T.reshape(-1)})
    return float(pingouin.friedman(data=df, dv="rate", within="agent", subject="block")["p_unc"].iloc[0])


def min_friedman_p(n_points: int, k: int) -> float:
    """The smallest p a Friedman test of ``k`` agents over ``n_points`` blocks can give (one
    agent order in every block): Q = n (k - 1), chi-square with k - 1 degrees of freedom."""
    from scipy.stats import chi2

    return float(chi2.sf(n_points * (k - 1), k - 1))


def nemenyi(rates: Mapping[str, Sequence[float]], agents: Sequence[str]) -> dict[str, dict[str, float]]:
    """Nemenyi post-hoc p-values ``[a][b]`` after the Friedman test (scikit-posthocs)."""
    import scikit_posthocs

    x = _matrix(rates, agents)
    p = scikit_posthocs.posthoc_nemenyi_friedman(x)
    p = np.asarray(p, dtype=float)
    return {a: {b: float(p[i, j]) for j, b in enumerate(agents)} for i, a in enumerate(agents)}


def iqm_interval(scores: np.ndarray, *, reps: int, confidence: float, seed: int = 0
                 ) -> tuple[float, float, float]:
    """IQM of ``scores`` ``[seeds, tasks]`` and its stratified-bootstrap interval (rliable).

    With one seed the interval collapses to the point (there is nothing to resample).
    """
    from rliable import library as rly
    from rliable import metrics

    scores = np.asarray(scores, dtype=float)
    if scores.ndim == 1:
        scores = scores[:, None]
    if scores.size == 0 or not np.isfinite(scores).all():
        return (math.nan, math.nan, math.nan)
    logging.getLogger("absl").setLevel(logging.WARNING)  # rliable logs every estimate
    # rliable 1.2's StratifiedBootstrap.update_indices draws its resamples from the global
    # np.random, not from the random_state it is given: seed that, and put it back after.
    global_state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            # rliable hands arch a RandomState, which arch deprecates (still the documented API)
            warnings.filterwarnings("ignore", "random_state is deprecated", FutureWarning)
            point, ci = rly.get_interval_estimates(
                {"x": scores}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps,
                confidence_interval_size=confidence, random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(global_state)
    return float(point["x"][0]), float(ci["x"][0, 0]), float(ci["x"][1, 0])
