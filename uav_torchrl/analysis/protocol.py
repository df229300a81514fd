"""The paper's protocol, per experiment and seed: gather finished runs, tabulate, plot.

``python -m uav_torchrl.analysis.protocol collect RUN_DIR... --dest outputs/reference`` copies
each run's small artifacts to ``DEST/runs/<experiment>/seed<k>/`` (``metrics.csv``,
``config.yaml``, ``summary.json``, ``reflight.json``, ``learning_curves.png``) and its exported
policy to ``DEST/policies/<experiment>/seed<k>.pt`` (experiment and seed read from the run's
``config.yaml``); its target critic ``critic.pt``, when it has one, goes to both:
``DEST/runs/<experiment>/seed<k>/critic.pt`` and ``DEST/policies/<experiment>/seed<k>.critic.pt``
(a stale one from an earlier collection is removed). A run that has not finished both stages is
refused unless ``--partial``.

``python -m uav_torchrl.analysis.protocol report --dest outputs/reference`` writes
``DEST/learning/protocol.md`` (the rates of Table 1 per experiment and seed, their mean and
spread over seeds beside the paper's; for runs that evaluated during training, their
validation rows and wall time; with ``--compare OTHER_DEST``, the re-flown rates beside
another collection's with Welch's t-test) and one Figure-7 PNG per experiment with a line per
seed, plus ``protocol_all.png`` (every experiment's seed-mean curve).

``python -m uav_torchrl.analysis.protocol gather SWEEP_DIR... --dest DEST`` does all three for
a finished Hydra sweep: re-flies every run found under the directories that has no
``reflight.json`` yet (500 fresh worlds, seed 10000, clean and disturbed), collects the runs
and writes the report.
"""

from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from uav_torchrl.analysis.ablation import episodes_to_reach
from uav_torchrl.evaluate.learning_world import (
    LearningWorld,
    run_disturbances,
    run_learning_world,
    worlds_line,
)
from uav_torchrl.evaluate.paper import TABLE1
from uav_torchrl.pipeline.episodes import read_metrics_csv
from uav_torchrl.pipeline.export import CRITIC_FILE, critic_companion
from uav_torchrl.pipeline.figures import rolling_rate

ARTIFACTS = ("metrics.csv", "config.yaml", "summary.json", "reflight.json", "learning_curves.png",
             "eval.csv", "eval_curve.png")
#: The re-flight of :func:`gather` (the worlds the protocol tables name).
REFLIGHT_WORLDS, REFLIGHT_SEED = 500, 10_000
OUTCOMES = ("hit", "crash", "lost")
ORDER = ("dqn", "ddpg", "robust_ddpg", "td3", "robust_td3", "sac")


def _run_identity(run: Path) -> tuple[str, int]:
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    try:
        return str(cfg["experiment_name"]), int(cfg["seed"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{run / 'config.yaml'}: no experiment_name / seed") from err


def collect(runs: list[Path], dest: Path, *, partial: bool = False) -> list[Path]:
    """Copy each run's artifacts, policy and critic under ``dest``; return the seed directories."""
    written = []
    for run in runs:
        summary_path = run / "summary.json"
        if not summary_path.exists():
            raise FileNotFoundError(f"{summary_path}: the run has written no summary yet")
        summary = json.loads(summary_path.read_text())
        if not summary.get("completed") and not partial:
            raise ValueError(f"{run}: the run stopped at episode {summary.get('episodes')} "
                             f"({summary.get('interrupted') or 'not completed'}); pass --partial to collect "
                             "it anyway")
        name, seed = _run_identity(run)
        out = dest / "runs" / name / f"seed{seed}"
        out.mkdir(parents=True, exist_ok=True)
        for f in ARTIFACTS:
            if (run / f).exists():
                shutil.copy2(run / f, out / f)
        policy = dest / "policies" / name / f"seed{seed}.pt"
        policy.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(run / "policy.pt", policy)
        best = policy.with_name(f"seed{seed}.best.pt")
        if (run / "best.pt").exists():
            shutil.copy2(run / "best.pt", best)
        else:
            best.unlink(missing_ok=True)
        for copy in (critic_companion(policy), out / CRITIC_FILE):
            if (run / CRITIC_FILE).exists():
                shutil.copy2(run / CRITIC_FILE, copy)
            else:  # an earlier collection's critic would pair with this policy
                copy.unlink(missing_ok=True)
        written.append(out)
    return written


@dataclass
class SeedResult:
    experiment: str
    seed: int
    episodes: int
    learning: dict
    exploiting: dict
    reflight: dict
    outcomes: list[str]
    returns: list[float]
    completed: bool
    #: the learning world (its sigmas and per-world ranges) and the (sigma_xdot, sigma_ydot,
    #: sigma_psidot_deg) of the exploiting stage (``trainer.exploit_sigma_*``), from the config
    learning_world: LearningWorld
    exploit_sigma: tuple[float, float, float]
    wall_clock_s: float | None = None
    validation: dict | None = None  #: summary.json's "validation" (runs that evaluated)

    @property
    def to70(self) -> int | None:
        return episodes_to_reach(self.outcomes, 0.7, 100)


def load(dest: Path) -> dict[str, list[SeedResult]]:
    """Every ``dest/runs/<experiment>/seed<k>``, grouped by experiment, seeds in order."""
    found: dict[str, list[SeedResult]] = {}
    for d in sorted((dest / "runs").glob("*/seed*")):
        summary = json.loads((d / "summary.json").read_text())
        learning = [r for r in read_metrics_csv(d / "metrics.csv") if r.stage == "learning"]
        reflight = json.loads((d / "reflight.json").read_text()) if (d / "reflight.json").exists() else {}
        exploit_sigma = run_disturbances(d / "config.yaml")[1]
        found.setdefault(d.parent.name, []).append(SeedResult(
            d.parent.name, int(d.name.removeprefix("seed")), int(summary["episodes"]),
            summary["learning"], summary["exploiting"], reflight,
            [r.outcome for r in learning], [r.ret for r in learning],
            bool(summary.get("completed")), run_learning_world(d / "config.yaml"), exploit_sigma,
            summary.get("wall_clock_s"), summary.get("validation")))
    return dict(sorted(found.items(), key=lambda kv: ORDER.index(kv[0]) if kv[0] in ORDER else 99))


def _pct(x) -> str:
    return "–" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{100 * x:.1f}"


def _mean_sd(values: list[float]) -> str:
    v = np.asarray([x for x in values if x is not None and not np.isnan(x)], dtype=float)
    if v.size == 0:
        return "–"
    return f"{100 * v.mean():.1f}" + (f" ± {100 * v.std(ddof=1):.1f}" if v.size > 1 else "")


def table(results: dict[str, list[SeedResult]]) -> str:
    """Markdown: one row per experiment and seed, then the mean ± sd over seeds and the paper."""
    head = ("| experiment | seed | episodes | learning hit / crash / lost (%) | exploiting hit / "
            "crash / lost (%) | re-flown clean / disturbed hit (%) | episodes to 70 % (rolling 100) |\n"
            "|---|---|---:|---|---|---|---:|")
    lines = [head]
    for name, seeds in results.items():
        for r in seeds:
            lines.append(
                f"| {name} | {r.seed} | {r.episodes}{'' if r.completed else ' (stopped)'} | "
                + " / ".join(_pct(r.learning.get(o)) for o in OUTCOMES) + " | "
                + " / ".join(_pct(r.exploiting.get(o)) for o in OUTCOMES) + " | "
                + " / ".join(_pct(r.reflight.get(k, {}).get("hit")) for k in ("clean", "disturbed"))
                + f" | {r.to70 if r.to70 is not None else 'never'} |")
    lines += ["", "Mean ± sd over seeds (hit rates, %), beside the paper's Table 1:", "",
              "| experiment | seeds | learning hit | paper | exploiting hit | paper | re-flown clean "
              "| re-flown disturbed |",
              "|---|---:|---|---:|---|---:|---|---|"]
    for name, seeds in results.items():
        paper = ({stage: f"{100 * rates['hit']:.1f}" for stage, rates in TABLE1[name].items()}
                 if name in TABLE1 else {"learning": "–", "exploiting": "–"})
        lines.append(
            f"| {name} | {len(seeds)} | {_mean_sd([r.learning.get('hit') for r in seeds])} | "
            f"{paper['learning']} | {_mean_sd([r.exploiting.get('hit') for r in seeds])} | "
            f"{paper['exploiting']} | "
            f"{_mean_sd([r.reflight.get('clean', {}).get('hit') for r in seeds])} | "
            f"{_mean_sd([r.reflight.get('disturbed', {}).get('hit') for r in seeds])} |")
    return "\n".join(lines)


def validation_table(results: dict[str, list[SeedResult]]) -> str:
    """Markdown: wall time and validation rows of the runs that evaluated during training
    (empty when none did)."""
    rows = [r for seeds in results.values() for r in seeds if r.validation]
    if not rows:
        return ""
    lines = ["| experiment | seed | wall (min) | frames | best validation clean / disturbed hit (%) "
             "| at (s) | last validation clean / disturbed hit (%) |",
             "|---|---|---:|---:|---|---:|---|"]
    for r in rows:
        best, last = r.validation["best"], r.validation["last"]
        lines.append(f"| {r.experiment} | {r.seed} | {r.wall_clock_s / 60:.1f} | {last['frames']} | "
                     f"{_pct(best['clean_hit'])} / {_pct(best['disturbed_hit'])} | "
                     f"{best['wall_s']:.0f} | {_pct(last['clean_hit'])} / "
                     f"{_pct(last['disturbed_hit'])} |")
    walls = [r.wall_clock_s for seeds in results.values() for r in seeds if r.wall_clock_s]
    worlds = rows[0].validation["worlds"]
    return (f"Evaluation during training ({worlds} validation worlds, seeds from "
            f"{rows[0].validation['seed']}; best: the highest disturbed hit, which `best.pt` "
            f"holds). Wall time per run: {min(walls) / 60:.1f}-{max(walls) / 60:.1f} min, "
            f"{sum(walls) / 60:.0f} min in all.\n\n" + "\n".join(lines))


def compare_table(results: dict[str, list[SeedResult]], other: dict[str, list[SeedResult]],
                  labels: tuple[str, str]) -> str:
    """Markdown: re-flown clean / disturbed hit of two collections per experiment, mean ± sd over
    seeds, and Welch's t-test (two-sided p) of each difference."""
    from scipy.stats import ttest_ind

    lines = [f"| experiment | condition | {labels[0]} | {labels[1]} | difference | Welch p |",
             "|---|---|---|---|---:|---:|"]
    for name in [n for n in results if n in other]:
        for cond in ("clean", "disturbed"):
            a = [r.reflight[cond]["hit"] for r in results[name] if r.reflight]
            b = [r.reflight[cond]["hit"] for r in other[name] if r.reflight]
            if not a or not b:
                continue
            p = ttest_ind(a, b, equal_var=False).pvalue if len(a) > 1 and len(b) > 1 else float("nan")
            diff = 100 * (np.mean(a) - np.mean(b))
            lines.append(f"| {name} | {cond} | {_mean_sd(a)} ({len(a)}) | {_mean_sd(b)} ({len(b)}) | "
                         f"{diff:+.1f} | {'–' if np.isnan(p) else f'{p:.2f}'} |")
    return "\n".join(lines)


def gather(sweeps: list[Path], dest: Path, *, partial: bool = False) -> list[Path]:
    """Re-fly (where not yet done), collect and report every run found under ``sweeps``."""
    from uav_torchrl.analysis.reflight import reflight

    runs = sorted({p.parent for d in sweeps for p in Path(d).rglob("summary.json")
                   if (p.parent / "run.json").exists()})
    if not runs:
        raise FileNotFoundError(f"{', '.join(map(str, sweeps))}: no finished runs (summary.json "
                                "beside run.json) there")
    for run in runs:
        if not (run / "reflight.json").exists() and (run / "policy.pt").exists():
            res = reflight(run / "policy.pt", num_worlds=REFLIGHT_WORLDS, seed=REFLIGHT_SEED)
            (run / "reflight.json").write_text(json.dumps(res, indent=2))
            print(f"{run}: re-flown, clean hit {100 * res['clean']['hit']:.1f} %, disturbed "
                  f"{100 * res['disturbed']['hit']:.1f} %", flush=True)
    return collect(runs, dest, partial=partial)


def plot(results: dict[str, list[SeedResult]], out_dir: Path, window: int = 500) -> list[Path]:
    """Hit rate over the latest ``window`` learning episodes, per seed and per experiment."""
    from matplotlib.figure import Figure

    paths = []
    fig_all = Figure(figsize=(7, 4.2), layout="constrained")
    ax_all = fig_all.subplots()
    for name, seeds in results.items():
        fig = Figure(figsize=(7, 4.2), layout="constrained")
        ax = fig.subplots()
        curves = []
        for r in seeds:
            hit = 100 * rolling_rate(r.outcomes, "hit", window)
            ax.plot(np.arange(1, hit.size + 1), hit, label=f"seed {r.seed}")
            curves.append(hit)
        n = min(c.size for c in curves)
        ax_all.plot(np.arange(1, n + 1), np.mean([c[:n] for c in curves], axis=0),
                    label=f"{name} ({len(seeds)} seeds)")
        ax.set(xlabel="learning episode", ylabel=f"hit rate over latest {window} (%)",
               title=f"{name}: learning stage", ylim=(0, 100))
        ax.grid(alpha=0.3)
        ax.legend()
        p = out_dir / f"protocol_{name}.png"
        fig.savefig(p, dpi=110)
        paths.append(p)
    ax_all.set(xlabel="learning episode", ylabel=f"hit rate over latest {window} (%)",
               title="learning stage, mean over seeds", ylim=(0, 100))
    ax_all.grid(alpha=0.3)
    ax_all.legend()
    p = out_dir / "protocol_all.png"
    fig_all.savefig(p, dpi=110)
    return [*paths, p]


def main(argv: list[str] | None = None):
    ap = argparse.ArgumentParser(prog="python -m uav_torchrl.analysis.protocol",
                                 description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("collect", help="copy finished runs under DEST")
    c.add_argument("runs", nargs="+", type=Path)
    c.add_argument("--dest", type=Path, default=Path("outputs/reference"))
    c.add_argument("--partial", action="store_true", help="also collect runs that stopped early")
    r = sub.add_parser("report", help="write DEST/learning/protocol.md and its figures")
    g = sub.add_parser("gather", help="re-fly, collect and report the runs of sweep directories")
    g.add_argument("sweeps", nargs="+", type=Path)
    g.add_argument("--partial", action="store_true", help="also collect runs that stopped early")
    for q in (r, g):
        q.add_argument("--dest", type=Path, default=Path("outputs/reference"))
        q.add_argument("--compare", type=Path, default=None, metavar="OTHER_DEST",
                       help="also tabulate the re-flown rates beside this collection's (Welch)")
    args = ap.parse_args(argv)
    if args.cmd == "collect":
        out = collect(args.runs, args.dest, partial=args.partial)
        print("\n".join(map(str, out)))
        return out
    if args.cmd == "gather":
        gather(args.sweeps, args.dest, partial=args.partial)
    results = load(args.dest)
    if not results:
        raise SystemExit(f"{args.dest / 'runs'}: no collected runs")
    out_dir = args.dest / "learning"
    out_dir.mkdir(parents=True, exist_ok=True)
    text = table(results)
    (out_dir / "protocol.md").write_text(
        "# The paper's protocol (5000 learning + 2000 exploiting episodes), per experiment and seed\n\n"
        "Written by `python -m uav_torchrl.analysis.protocol report`. Learning-stage rates: the last "
        "500 learning episodes; exploiting-stage: all exploiting episodes; re-flown: the exported "
        "policy on 500 fresh worlds (seed 10000), clean and disturbed (σ = 10 / 10 / 5°). "
        + worlds_line({n: {r.seed: r.learning_world for r in seeds} for n, seeds in results.items()},
                      [r.exploit_sigma for seeds in results.values() for r in seeds]) + "\n\n" + text + "\n"
        + _section(validation_table(results))
        + (_section(f"Re-flown rates beside `{args.compare}` (mean ± sd over seeds, seeds in "
                    "brackets; Welch's t-test, two-sided):\n\n"
                    + compare_table(results, load(args.compare), (str(args.dest), str(args.compare))))
           if args.compare else ""))
    plot(results, out_dir)
    print(text)
    return text


def _section(text: str) -> str:
    return f"\n{text}\n" if text else ""


if __name__ == "__main__":
    main()
