"""Ablation of a training recipe across conditions: one policy per run, flown on every condition.

A *study file* (YAML) lists rows; each row is one recipe flown with several seeds::

    runs_root: outputs/reference/recipe/runs     # run directories <runs_root>/<name>_s<seed>
    worlds: 500                                   # fresh worlds per condition
    world_seed: 300000                            # their seed: a validation set of its own
    rows:
      - name: rand_dist
        setting: randomised worlds + disturbed learning
        command: python -m uav_torchrl.train +experiment=td3 '+settings=[fast,randomised_worlds]' ...
        seeds: [0, 1, 2]

``python -m uav_torchrl.analysis.recipe STUDY.yaml --out DIR`` flies the last exported policy
of every run (``policy.pt``: no checkpoint selection) on each condition of :data:`CONDITIONS`,
the same worlds and disturbance draws for every policy, caches the rates in the run's
``conditions.json`` (keyed by worlds, seed and the policy file's digest), and writes
``DIR/recipe.md`` (hit % mean ± sd over seeds and per seed, per condition; the command of every
row), ``DIR/recipe.png`` (per condition, the rows' means with their seeds as dots) and
``DIR/recipe_curves.png`` (each run's validation hit, ``eval.csv``, against collected frames).

The worlds are deployed from ``world_seed`` (default 300000): apart from the report's worlds
(100000 + i), the training validation worlds (200000 + i, which ``best.pt`` was chosen on) and
every training stream, so a recipe chosen here is not chosen on the report's worlds.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml

from uav_torchrl.pipeline.evaluator import read_eval_csv
from uav_torchrl.pipeline.export import load_policy
from uav_torchrl.pipeline.flights import EXPLOITING_DISTURBANCE, HEADLINE_CONDITIONS, fly_policy

__all__ = ["CONDITIONS", "RecipeRow", "fly_conditions", "load_rows", "table", "main"]

#: condition -> (motion disturbance sigmas, world overrides): the report's headline conditions.
CONDITIONS = HEADLINE_CONDITIONS
CACHE = "conditions.json"


@dataclass
class RecipeRow:
    name: str
    setting: str
    command: str
    seeds: list[int]
    #: seed -> condition -> hit fraction (runs without a policy are absent)
    hits: dict[int, dict[str, float]] = field(default_factory=dict)
    #: seed -> [(frames, disturbed validation hit)] from eval.csv
    curves: dict[int, list[tuple[int, float]]] = field(default_factory=dict)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def fly_conditions(policy_path: Path, *, worlds: int, seed: int, threads: int = 1) -> dict:
    """Hit, crash and lost fractions of one exported policy in every condition, cached
    beside it in ``conditions.json`` (flown again when the policy file or the worlds change)."""
    cache = policy_path.parent / CACHE
    key = {"policy": policy_path.name, "digest": _digest(policy_path), "worlds": worlds,
           "seed": seed, "conditions": sorted(CONDITIONS)}
    if cache.exists():
        stored = json.loads(cache.read_text())
        if stored.get("key") == key:
            return stored["rates"]
    torch.set_num_threads(threads)
    actor, world = load_policy(policy_path)
    rates = {}
    for name, (sigma, overrides) in CONDITIONS.items():
        # eager: each condition is a new world config, and compiling the step for each
        # (30-95 s) costs more than the flights
        res = fly_policy(actor, dataclasses.replace(world, compile_step=False, **overrides),
                         num_worlds=worlds, seed=seed, disturbance=sigma)
        rates[name] = res.rates()
    tmp = cache.with_suffix(".tmp")
    tmp.write_text(json.dumps({"key": key, "rates": rates}, indent=2))
    tmp.replace(cache)
    return rates


def load_rows(spec: dict, *, threads: int = 1) -> list[RecipeRow]:
    """Every row of a study file with its runs' condition rates and validation curves."""
    root = Path(spec["runs_root"])
    worlds, seed = int(spec.get("worlds", 500)), int(spec.get("world_seed", 300_000))
    rows = []
    for r in spec["rows"]:
        row = RecipeRow(str(r["name"]), str(r.get("setting", r["name"])), str(r.get("command", "")),
                        [int(s) for s in r.get("seeds", [0])])
        for s in row.seeds:
            run = root / f"{row.name}_s{s}"
            if (run / "policy.pt").exists():
                rates = fly_conditions(run / "policy.pt", worlds=worlds, seed=seed, threads=threads)
                row.hits[s] = {c: rates[c]["hit"] for c in CONDITIONS}
                print(f"{run.name}: " + ", ".join(f"{c} {100 * h:.1f}%" for c, h in row.hits[s].items()),
                      flush=True)
            if (run / "eval.csv").exists():
                row.curves[s] = [(e.frames, e.disturbed_hit) for e in read_eval_csv(run / "eval.csv")]
        rows.append(row)
    return rows


def _cell(values: list[float]) -> str:
    if not values:
        return "–"
    pct = np.array(values) * 100
    sd = f" ± {pct.std(ddof=1):.1f}" if len(pct) > 1 else ""
    return f"{pct.mean():.1f}{sd} ({', '.join(f'{v:.1f}' for v in pct)})"


def table(rows: list[RecipeRow], worlds: int, seed: int) -> str:
    """The markdown table: one line per row, hit % mean ± sd (per seed) per condition."""
    names = list(CONDITIONS)
    head = " | ".join(f"{c} hit % mean ± sd (per seed)" for c in names)
    lines = [f"Hit % of each run's last policy on {worlds} fresh worlds per condition (world seed "
             f"{seed}, the same worlds and draws for every policy; `disturbed`: σ = "
             f"{EXPLOITING_DISTURBANCE[0]:g} / {EXPLOITING_DISTURBANCE[1]:g} m/s, "
             f"{EXPLOITING_DISTURBANCE[2]:g}°/s; `density_0.5`: threat density 0.5, clean).", "",
             f"| row | setting | seeds | {head} |", "|---|---|---:|" + "---|" * len(names)]
    for r in rows:
        cells = " | ".join(_cell([h[c] for h in r.hits.values()]) for c in names)
        lines.append(f"| {r.name} | {r.setting} | {len(r.hits)} | {cells} |")
    lines += ["", "Commands:", ""]
    lines += [f"- `{r.name}` (seeds {', '.join(map(str, r.seeds))}): `{r.command}`" for r in rows]
    return "\n".join(lines) + "\n"


def plot(rows: list[RecipeRow], out: Path) -> None:
    from matplotlib.figure import Figure

    names = list(CONDITIONS)
    fig = Figure(figsize=(3.2 * len(names), 0.35 * len(rows) + 1.8), layout="constrained")
    axes = fig.subplots(1, len(names), sharey=True)
    for ax, c in zip(np.atleast_1d(axes), names):
        for i, r in enumerate(rows):
            vals = [100 * h[c] for h in r.hits.values()]
            if vals:
                ax.barh(i, np.mean(vals), color=f"C{i % 10}", alpha=0.5)
                ax.plot(vals, [i] * len(vals), "k.", ms=5)
        seen = [100 * h[c] for r in rows for h in r.hits.values()]
        if seen:  # zoom on the spread: the rows differ by points, not tens of points
            ax.set_xlim(max(0.0, min(seen) - 5), min(100.0, max(seen) + 2))
        ax.set_yticks(range(len(rows)), [r.name for r in rows])
        ax.invert_yaxis()
        ax.set_title(c)
        ax.set_xlabel("hit %")
        ax.grid(axis="x", alpha=0.3)
    fig.savefig(out / "recipe.png", dpi=110)

    fig = Figure(figsize=(7.5, 4.2), layout="constrained")
    ax = fig.subplots()
    for i, r in enumerate(rows):
        for j, (_, pts) in enumerate(sorted(r.curves.items())):
            if pts:
                f, h = zip(*pts)
                ax.plot(np.array(f) / 1e3, 100 * np.array(h), color=f"C{i % 10}",
                        linestyle=["-", "--", ":"][j % 3], label=r.name if j == 0 else None)
    ax.set_xlabel("collected frames (thousands)")
    ax.set_ylabel("disturbed validation hit % (eval.csv)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(out / "recipe_curves.png", dpi=110)


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description="Fly every run of a recipe study on every condition "
                                             "and tabulate (recipe.md, recipe.png).")
    ap.add_argument("study")
    ap.add_argument("--out", required=True)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    spec = yaml.safe_load(Path(args.study).read_text())
    if not isinstance(spec, dict) or not isinstance(spec.get("rows"), list) or "runs_root" not in spec:
        raise SystemExit(f"{args.study}: a study file needs 'runs_root' and a list of 'rows'")
    rows = load_rows(spec, threads=args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = table(rows, int(spec.get("worlds", 500)), int(spec.get("world_seed", 300_000)))
    (out / "recipe.md").write_text(md)
    plot(rows, out)
    print(md)
    return md


if __name__ == "__main__":
    main()
