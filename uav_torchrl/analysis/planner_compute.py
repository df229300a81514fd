"""How the planner's hit rate moves with its compute: samples x horizon -> hit %, ms per decision.

Flies :class:`~uav_torchrl.planners.MPPIPlanner` with each setting on the same *validation*
worlds (deployed from seeds ``world_seed .. world_seed + worlds - 1``, 200000 by default: not
the report's paired worlds, which start at 100000) in each condition, and times its decisions.
The planner's default is chosen on this table; the report's worlds never are.

Run::

    python -m uav_torchrl.analysis.planner_compute --worlds 200 --out outputs/reference/planner \\
        --settings "samples=64,horizon=20" "samples=256,horizon=20" "samples=64,horizon=40"

``--knowledge sensor`` (or ``memory``) flies :class:`~uav_torchrl.planners.SensedPlanner`
instead: the same planner told only the threats the UAV's sensor has seen (now, or so far).

Writes ``compute.md`` (the table), ``compute.json`` (every row) and ``compute.png`` (hit %
against ms per decision, one line per condition) into ``--out``, and ``knowledge.png`` (hit %
per condition, a bar per knowledge) when the rows know different things. ``--recheck SETTING`` flies
every world a row failed again with a stronger setting and counts those it fails again (the
worlds more compute does not solve). ``ms / decision`` is the wall
time of one planner call for all the running worlds of the batch over the number of worlds
planned, on this machine's threads (``--threads``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from uav_torchrl.envs import Outcome, UAVWorldConfig, deploy_from_seeds
from uav_torchrl.pipeline.flights import HEADLINE_CONDITIONS, fly_policy
from uav_torchrl.planners import KNOWLEDGE, MPPIPlanner, PlannerConfig, make_planner

__all__ = ["CONDITIONS", "parse_setting", "measure", "main"]

#: name -> (world overrides, disturbance): the report's headline conditions.
CONDITIONS = {name.replace("_", " "): c for name, c in HEADLINE_CONDITIONS.items()}


def parse_setting(text: str) -> dict:
    """``"samples=64,horizon=20"`` -> ``{"samples": 64, "horizon": 20}`` (values as in
    :class:`PlannerConfig`; an unknown key is refused by name)."""
    fields = {f.name: f for f in dataclasses.fields(PlannerConfig)}
    out = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = part.partition("=")
        if not sep or key not in fields:
            raise SystemExit(f"--settings {text!r}: {part!r} is not key=value with a key of "
                             f"{sorted(fields)}")
        default = getattr(PlannerConfig(), key)
        out[key] = (value if isinstance(default, str) else
                    tuple(float(v) for v in value.split("/")) if isinstance(default, tuple)
                    else type(default)(float(value)) if not isinstance(default, bool)
                    else value.lower() in ("1", "true", "yes"))
    PlannerConfig(**out)  # bad values are refused here, by name
    return out


class _Timed:
    """The planner, timing every call and counting the worlds it planned."""

    def __init__(self, planner) -> None:
        self.planner, self.seconds, self.planned, self.calls = planner, 0.0, 0, 0

    def __call__(self, td):
        running = int((td["state"]["outcome"] == int(Outcome.RUNNING)).sum())
        t0 = time.perf_counter()
        out = self.planner(td)
        self.seconds += time.perf_counter() - t0
        self.planned += running
        self.calls += 1
        return out


def measure(setting: dict, condition: str, *, worlds: int, world_seed: int, noise_seed: int,
            warmup: bool = True, recheck: dict | None = None, knowledge: str = "world") -> dict:
    """One row: the planner with ``setting`` and ``knowledge`` (:data:`KNOWLEDGE`) flown on
    ``worlds`` validation worlds; with
    ``recheck`` (a stronger setting), the worlds it failed are flown again with that one
    (same worlds, same disturbance seed) and the row counts those failed again."""
    disturbance, extra = CONDITIONS[condition]
    world = UAVWorldConfig(check_actions=False, compile_step=False, **extra)
    scen = deploy_from_seeds(range(world_seed, world_seed + worlds), world)
    planner_world = dataclasses.replace(world, sigma_xdot=disturbance[0],
                                        sigma_ydot=disturbance[1],
                                        sigma_psidot_deg=disturbance[2])
    if warmup:  # compile its rollout step off the clock (batches of 1 are a graph of their own)
        warm = MPPIPlanner(planner_world, setting)
        for n in (min(2, worlds), 1):
            warm.reset()
            warm.act({k: scen[k][:n] for k in scen.keys()})
    timed = _Timed(make_planner(planner_world, setting, knowledge))
    res = fly_policy(timed, world, seed=noise_seed, scenarios=scen, disturbance=disturbance)
    cfg = PlannerConfig(**setting)
    failed = (res.outcome != int(Outcome.HIT)).nonzero().squeeze(-1)
    again = None
    if recheck is not None and failed.numel():
        second = fly_policy(make_planner(planner_world, recheck, knowledge), world, seed=noise_seed,
                            scenarios=scen[failed], disturbance=disturbance)
        again = (world_seed + failed[second.outcome != int(Outcome.HIT)]).tolist()
    elif recheck is not None:
        again = []
    return {"condition": condition, **dataclasses.asdict(cfg), "knowledge": knowledge,
            **res.rates(), "worlds": worlds,
            "failed": int(failed.numel()), "failed_seeds": (world_seed + failed).tolist(),
            "recheck": recheck, "failed_again_seeds": again,
            "ms_per_decision": 1000 * timed.seconds / max(timed.planned, 1),
            "ms_per_batch_call": 1000 * timed.seconds / max(timed.calls, 1),
            "mean_length": float(res.length.float().mean())}


def _table(rows: list[dict]) -> str:
    again = any(r.get("failed_again_seeds") is not None for r in rows)
    lines = ["| condition | knows | samples | horizon | cost-to-go | hit % | crash % | lost % | "
             "ms / decision | ms / call (all worlds) |" + (" failed | failed again |" if again else ""),
             "|---|---|---:|---:|---|---:|---:|---:|---:|---:|" + ("---:|---:|" if again else "")]
    for r in rows:
        extra = ""
        if again:
            re = r.get("recheck") or {}
            extra = (f" {r['failed']} of {r['worlds']} | {len(r['failed_again_seeds'] or [])} "
                     f"({re.get('samples', '?')} x {re.get('horizon', '?')}) |")
        lines.append(f"| {r['condition']} | {r['knowledge']} | {r['samples']} | "
                     f"{r['horizon']} | {r['cost_to_go']} | "
                     f"{100 * r['hit']:.1f} | {100 * r['crash']:.1f} | {100 * r['lost']:.1f} | "
                     f"{r['ms_per_decision']:.2f} | {r['ms_per_batch_call']:.0f} |" + extra)
    return "\n".join(lines) + "\n"


def _figure(rows: list[dict], path: Path) -> None:
    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.subplots()
    line = lambda r: (r["condition"], r["knowledge"])  # noqa: E731
    for cond, knows in dict.fromkeys(line(r) for r in rows):
        sel = sorted((r for r in rows if line(r) == (cond, knows)), key=lambda r: r["ms_per_decision"])
        ax.plot([r["ms_per_decision"] for r in sel], [100 * r["hit"] for r in sel], marker="o",
                label=cond if knows == "world" else f"{cond}, knows: {knows}")
        for r in sel:
            ax.annotate(f"{r['samples']}x{r['horizon']}{' g' if r['cost_to_go'] == 'grid' else ''}",
                        (r["ms_per_decision"], 100 * r["hit"]), fontsize=7,
                        textcoords="offset points", xytext=(3, 3))
    ax.set_xscale("log")
    ax.set_xlabel("ms per decision and world (log)")
    ax.set_ylabel("hit % (validation worlds)")
    ax.legend()
    fig.savefig(path, dpi=110)


def _knowledge_figure(rows: list[dict], path: Path) -> None:
    """Hit % per condition, one bar per knowledge (of each, the row with the most compute)."""
    best: dict[tuple[str, str], dict] = {}
    for r in rows:
        key = (r["condition"], r["knowledge"])
        if key not in best or r["samples"] * r["horizon"] > best[key]["samples"] * best[key]["horizon"]:
            best[key] = r
    conditions = list(dict.fromkeys(c for c, _ in best))
    present = {k for _, k in best}
    knows = [k for k in KNOWLEDGE if k in present]
    fig = Figure(figsize=(6.4, 3.8), layout="constrained")
    ax = fig.subplots()
    width = 0.8 / len(knows)
    for j, k in enumerate(knows):
        xs = [i + (j - (len(knows) - 1) / 2) * width for i, c in enumerate(conditions) if (c, k) in best]
        hits = [100 * best[(c, k)]["hit"] for c in conditions if (c, k) in best]
        bars = ax.bar(xs, hits, width, label=f"knows: {k}")
        ax.bar_label(bars, fmt="%.1f", fontsize=7)
    ax.set_xticks(range(len(conditions)), conditions)
    ax.set_ylabel("hit % (validation worlds)")
    ax.set_ylim(0, 105)
    ax.legend(loc="lower left", fontsize=8)
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> list[dict]:
    ap = argparse.ArgumentParser(prog="python -m uav_torchrl.analysis.planner_compute",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--settings", nargs="+", default=["samples=64,horizon=20"],
                    help="planner settings, each 'key=value,...' of PlannerConfig")
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    ap.add_argument("--worlds", type=int, default=200, help="validation worlds per row")
    ap.add_argument("--world-seed", type=int, default=200000, help="first validation world's seed")
    ap.add_argument("--noise-seed", type=int, default=7, help="seed of the disturbances")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch threads")
    ap.add_argument("--out", type=Path, default=None, help="directory of compute.md/json/png")
    ap.add_argument("--knowledge", default="world", choices=list(KNOWLEDGE),
                    help="what the planner knows of the threats: every one (world), those its "
                    "sensor has seen this episode (memory) or sees now (sensor)")
    ap.add_argument("--recheck", default=None,
                    help="a stronger setting ('key=value,...') that re-flies every failed world")
    args = ap.parse_args(argv)
    if args.worlds < 1:
        raise SystemExit(f"--worlds={args.worlds}: expected an integer >= 1")
    settings = [parse_setting(s) for s in args.settings]
    recheck = parse_setting(args.recheck) if args.recheck else None
    torch.set_num_threads(args.threads)
    rows: list[dict] = []
    if args.out is not None and (args.out / "compute.json").is_file():
        rows = json.loads((args.out / "compute.json").read_text())["rows"]  # resume: keep rows
        for r in rows:
            r.setdefault("knowledge", "world")  # rows written before the planner could know less
    key = lambda s: json.dumps(dataclasses.asdict(PlannerConfig(**s)), sort_keys=True)  # noqa: E731
    done = {(r["condition"], r["setting"], r["knowledge"]) for r in rows}
    todo = [(c, s) for s in settings for c in args.conditions
            if (c, key(s), args.knowledge) not in done]
    for cond, setting in tqdm(todo, desc="planner compute", unit="row"):
        rows.append({**measure(setting, cond, worlds=args.worlds, world_seed=args.world_seed,
                               noise_seed=args.noise_seed, recheck=recheck,
                               knowledge=args.knowledge),
                     "setting": key(setting)})
        if args.out is not None:  # every finished row is kept, so a killed run resumes
            args.out.mkdir(parents=True, exist_ok=True)
            meta = {"worlds": args.worlds, "world_seed": args.world_seed,
                    "noise_seed": args.noise_seed, "threads": args.threads}
            tmp = args.out / ".compute.json.tmp"
            tmp.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
            tmp.replace(args.out / "compute.json")
    rows.sort(key=lambda r: (list(CONDITIONS).index(r["condition"]),
                             KNOWLEDGE.index(r["knowledge"]), r["samples"] * r["horizon"]))
    text = _table(rows)
    print(text)
    if args.out is not None:
        (args.out / "compute.md").write_text(text)
        _figure(rows, args.out / "compute.png")
        if len({r["knowledge"] for r in rows}) > 1:
            _knowledge_figure(rows, args.out / "knowledge.png")
    return rows


if __name__ == "__main__":
    main()
