"""Gather training runs into an ablation table and learning-curve figures.

A *study file* (YAML) lists rows; each row is one setting of one factor, flown with several
seeds::

    runs_root: /path/to/runs          # where the run directories live
    rows:
      - name: ddpg_paper               # run directories are <runs_root>/<name>_s<seed>
        factor: baseline
        setting: paper values
        command: python -m uav_torchrl.train +experiment=ddpg ...
        seeds: [0, 1]
      - name: robust_ddpg_protocol
        dir: outputs/reference/runs/robust_ddpg/seed{seed}   # another layout ({name}, {seed})
        seeds: [0, 1, 2]

``python -m uav_torchrl.analysis.ablation STUDY.yaml --out DIR`` reads each run's
``metrics.csv`` (and ``reflight.json`` when :mod:`uav_torchrl.analysis.reflight` has
re-flown the policy), writes ``DIR/ablation.md`` (one line per row: hit rate over the last
``--window`` learning episodes as mean and per-seed values, episodes, seeds, the exploiting
stage's hit rate where the runs have one, re-flown rates)
and ``DIR/curves_<factor>.png`` (rolling hit rate per seed, one panel per factor).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from uav_torchrl.pipeline.episodes import read_metrics_csv
from uav_torchrl.pipeline.figures import rolling_rate

__all__ = ["RowResult", "load_row", "episodes_to_reach", "main"]


@dataclass
class RowResult:
    name: str
    factor: str
    setting: str
    command: str
    seeds: list[int]
    outcomes: dict[int, list[str]] = field(default_factory=dict)  #: per seed, learning stage
    exploiting: dict[int, list[str]] = field(default_factory=dict)  #: per seed, if any
    reflight: dict[int, dict] = field(default_factory=dict)


def read_outcomes(metrics: Path, stage: str = "learning") -> list[str]:
    """Outcomes of the ``stage`` episodes (``learning`` / ``exploiting``) of a
    ``metrics.csv``, in order."""
    return [r.outcome for r in read_metrics_csv(metrics) if r.stage == stage]


def load_row(row: dict, runs_root: Path) -> RowResult:
    res = RowResult(row["name"], str(row.get("factor", "")), str(row.get("setting", "")),
                    str(row.get("command", "")), [int(s) for s in row.get("seeds", [0])])
    pattern = str(row.get("dir", str(runs_root / "{name}_s{seed}")))
    for seed in res.seeds:
        run = Path(pattern.format(name=res.name, seed=seed))
        if (run / "metrics.csv").exists():
            records = read_metrics_csv(run / "metrics.csv")
            res.outcomes[seed] = [r.outcome for r in records if r.stage == "learning"]
            exploiting = [r.outcome for r in records if r.stage == "exploiting"]
            if exploiting:
                res.exploiting[seed] = exploiting
        if (run / "reflight.json").exists():
            res.reflight[seed] = json.loads((run / "reflight.json").read_text())
    return res


def episodes_to_reach(outcomes: list[str], rate: float, window: int) -> int | None:
    """First episode at which the rolling hit rate over ``window`` episodes reaches ``rate``
    (counted only once ``window`` episodes exist); ``None`` if never."""
    hit = rolling_rate(outcomes, "hit", window)
    ok = np.nonzero(hit[window - 1:] >= rate)[0] if hit.size >= window else []
    return int(ok[0] + window) if len(ok) else None


def _fmt(values: list[float]) -> str:
    if not values:
        return "–"
    pct = [100 * v for v in values]
    return f"{np.mean(pct):.1f} ({', '.join(f'{v:.0f}' for v in pct)})"


def table(rows: list[RowResult], window: int) -> str:
    lines = ["| factor | setting | hit, last %d learning ep. (%%) mean (per seed) | episodes | seeds "
             "| exploiting stage, disturbed hit (%%) | re-flown clean hit (%%) "
             "| re-flown disturbed hit (%%) | first ep. at 70 %% rolling hit |" % window,
             "|---|---|---|---:|---:|---|---|---|---|"]
    for r in rows:
        last = [float(np.mean([o == "hit" for o in out[-window:]])) for out in r.outcomes.values() if out]
        eps = sorted({len(out) for out in r.outcomes.values()})
        exploit = [float(np.mean([o == "hit" for o in out])) for out in r.exploiting.values()]
        clean = [r.reflight[s]["clean"]["hit"] for s in r.seeds if s in r.reflight]
        dist = [r.reflight[s]["disturbed"]["hit"] for s in r.seeds if s in r.reflight]
        reach = [episodes_to_reach(out, 0.7, min(window, 100)) for out in r.outcomes.values()]
        reach_txt = ", ".join("never" if e is None else str(e) for e in reach) or "–"
        lines.append(f"| {r.factor} | {r.setting} | {_fmt(last)} | {'/'.join(map(str, eps)) or '–'} "
                     f"| {len(r.outcomes)} | {_fmt(exploit)} | {_fmt(clean)} | {_fmt(dist)} "
                     f"| {reach_txt} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[RowResult], path: Path, window: int, title: str) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    ax = fig.subplots()
    for i, r in enumerate(rows):
        color = f"C{i % 10}"
        for j, (seed, out) in enumerate(sorted(r.outcomes.items())):
            hit = rolling_rate(out, "hit", window)
            ax.plot(np.arange(1, hit.size + 1), 100 * hit, color=color, alpha=0.85,
                    linestyle=["-", "--", ":", "-."][j % 4],
                    label=f"{r.setting}" if j == 0 else None)
    ax.set_xlabel("learning episode")
    ax.set_ylabel(f"hit rate over latest {window} episodes (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description="Ablation table and curves from a study file.")
    ap.add_argument("study")
    ap.add_argument("--out", required=True)
    ap.add_argument("--window", type=int, default=100,
                    help="episodes of the rolling / final hit rate (default 100)")
    args = ap.parse_args(argv)
    spec = yaml.safe_load(Path(args.study).read_text())
    root = Path(spec["runs_root"])
    rows = [load_row(r, root) for r in spec["rows"]]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = table(rows, args.window)
    (out / "ablation.md").write_text(md)
    factors: dict[str, list[RowResult]] = {}
    for r in rows:
        for f in str(r.factor).split("+"):
            factors.setdefault(f.strip(), []).append(r)
    baseline = [r for r in rows if r.factor == "baseline"]
    for f, rs in factors.items():
        if f != "baseline":
            plot(baseline + [r for r in rs if r not in baseline], out / f"curves_{f}.png",
                 args.window, f"factor: {f}")
    print(md)
    return md


if __name__ == "__main__":
    main()
