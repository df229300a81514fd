"""``results.json``, ``details.json`` and ``REPORT.md`` of an evaluation (the figures they show:
:mod:`uav_torchrl.evaluate.figures`).

``results.json`` has a fixed schema, each number the mean over the agent's seeds:
``table1[algo][learning|exploiting][hit|crash|lost]``, ``table2[algo][flight_time_s|
path_length_m|outcome]``, ``sweeps[density|moving|noise]`` = ``{"values", "hit": {algo: [...]}}``,
``friedman[sweep][pair]`` p-values, ``attacked[algo][sigma]`` hit rates, ``seeds`` and
``commit``. ``details.json`` holds the per-seed numbers, the intervals over seeds, the post-hoc
tests and the fresh exploiting evaluation.
"""

from __future__ import annotations

import json
import math
import subprocess
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

import uav_torchrl.evaluate.paper as paper
from uav_torchrl.evaluate.agents import HEURISTIC, PLANNER, EvalAgent
from uav_torchrl.evaluate.ceiling import ceiling_figure, ceiling_markdown, ceiling_rows
from uav_torchrl.evaluate.figures import write_figures
from uav_torchrl.evaluate.learning_world import LearningWorld, worlds_line
from uav_torchrl.evaluate.stats import friedman_p, iqm_interval, min_friedman_p, nemenyi

__all__ = ["write_report", "git_commit", "FRIEDMAN_SETS"]

#: Table 3's tests: (Robust-DDPG, DDPG), (Robust-DDPG, DQN) and all three.
FRIEDMAN_SETS = (("robust_ddpg", "ddpg"), ("robust_ddpg", "dqn"), ("robust_ddpg", "ddpg", "dqn"))
_OUTCOMES = ("hit", "crash", "lost")


# -- results.json and details.json ----------------------------------------------------------
def git_commit(where: Path | None = None) -> str:
    """``git rev-parse HEAD`` of the checkout (``+dirty`` when tracked files differ)."""
    where = where or Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=where, capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=where, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _no_nan(x):
    """NaN (a stage without episodes, an undefined test) as JSON ``null``."""
    if isinstance(x, dict):
        return {k: _no_nan(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_no_nan(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _known(*xs) -> bool:
    return all(x is not None and not (isinstance(x, float) and math.isnan(x)) for x in xs)


def _mean(xs) -> float:
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    return float(np.mean(xs)) if xs else math.nan


class _Stats:
    def __init__(self, cfg: DictConfig) -> None:
        self.reps = int(cfg.stats.bootstrap_reps)
        self.conf = float(cfg.stats.confidence)

    def summary(self, per_seed: dict[int, float]) -> dict:
        """Mean, IQM and its stratified-bootstrap interval over seeds."""
        vals = [v for v in per_seed.values() if not math.isnan(v)]
        if not vals:
            return {"mean": math.nan, "iqm": math.nan, "lo": math.nan, "hi": math.nan, "n": 0}
        iqm, lo, hi = iqm_interval(np.asarray(vals)[:, None], reps=self.reps, confidence=self.conf)
        return {"mean": float(np.mean(vals)), "iqm": iqm, "lo": lo, "hi": hi, "n": len(vals)}


def _fmt(s: dict, pct: bool = True, digits: int = 1) -> str:
    """``mean [lo, hi] (n)`` in % (or raw); a single seed shows the value only."""
    if not s or s.get("n", 0) == 0 or math.isnan(s["mean"]):
        return "—"
    f = (lambda v: f"{100 * v:.{digits}f}") if pct else (lambda v: f"{v:.{digits}f}")
    if s["n"] == 1:
        return f"{f(s['mean'])} (1 seed)"
    return f"{f(s['mean'])} [{f(s['lo'])}, {f(s['hi'])}] ({s['n']} seeds)"


def _pct(v) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.1f}"


def _p(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "—"
    return f"{v:.3g}"


def write_report(cfg: DictConfig, out_dir: Path, agents: list[EvalAgent],
                 flights: dict, training: dict, overrides: list[str] = ()) -> dict:
    """Write every output of the evaluation into ``out_dir``; return ``results``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    st = _Stats(cfg)
    names = list(dict.fromkeys(a.name for a in agents))
    seeds = {n: sorted(a.seed for a in agents if a.name == n) for n in names}
    commit = git_commit()
    results: dict[str, Any] = {"table1": {}, "table2": {}, "sweeps": {}, "friedman": {},
                               "attacked": {}, "ceiling": ceiling_rows(flights), "seeds": seeds,
                               "commit": commit}
    details: dict[str, Any] = {"table1": {}, "fresh": {}, "table2": {}, "sweeps": {},
                               "iqm": {}, "nemenyi": {}, "attacked": {}, "training_worlds": {}}
    for n, per_seed in training.items():
        details["training_worlds"][n] = {
            s: {"learning": list(m["learning_sigma"]), "exploiting": list(m["exploit_sigma"]),
                "ranges": m.get("learning_ranges", {})} for s, m in per_seed.items()}

    # -- Table 1 ------------------------------------------------------------------------
    for n in names:
        if n in (HEURISTIC, PLANNER):
            src = {"learning": flights.get("fresh:clean", {}).get(n, {}),
                   "exploiting": flights.get("fresh:exploiting", {}).get(n, {})}
        elif n in training:
            src = {stage: {s: m[stage] for s, m in training[n].items()}
                   for stage in ("learning", "exploiting")}
        else:
            continue
        results["table1"][n], details["table1"][n] = {}, {}
        for stage, per_seed in src.items():
            if not per_seed:
                continue
            results["table1"][n][stage] = {k: _mean(r[k] for r in per_seed.values())
                                           for k in _OUTCOMES}
            details["table1"][n][stage] = {k: st.summary({s: r[k] for s, r in per_seed.items()})
                                           for k in _OUTCOMES}
    for point in ("exploiting", "clean"):
        for n, per_seed in flights.get(f"fresh:{point}", {}).items():
            details["fresh"].setdefault(n, {})[point] = {
                k: st.summary({s: r[k] for s, r in per_seed.items()}) for k in _OUTCOMES}

    # -- Table 2 ------------------------------------------------------------------------
    scen = flights.get("scenario:fixed", {})
    for n, per_seed in scen.items():
        outcomes = Counter(r["outcome"] for r in per_seed.values())
        results["table2"][n] = {
            "flight_time_s": _mean(r["flight_time_s"] for r in per_seed.values()),
            "path_length_m": _mean(r["path_length_m"] for r in per_seed.values()),
            "outcome": outcomes.most_common(1)[0][0]}
        details["table2"][n] = {s: {k: r[k] for k in ("outcome", "flight_time_s", "path_length_m")}
                                for s, r in per_seed.items()}

    # -- Experiment III and Table 3 -------------------------------------------------------
    for name in (cfg.sweeps.points if "sweeps" in cfg.parts else []):
        values = [float(v) for v in cfg.sweeps[name]["values"]]
        keys = [f"sweep:{name}={v:g}" for v in values]
        present = [n for n in names if all(n in flights.get(k, {}) for k in keys)]
        hit = {n: [_mean(r["hit"] for r in flights[k][n].values()) for k in keys] for n in present}
        results["sweeps"][name] = {"values": values, "hit": hit}
        details["sweeps"][name] = {n: [st.summary({s: r["hit"] for s, r in flights[k][n].items()})
                                       for k in keys] for n in present}
        details["iqm"][name] = {}
        for n in present:
            common = sorted(set.intersection(*(set(flights[k][n]) for k in keys)))
            mat = np.array([[flights[k][n][s]["hit"] for k in keys] for s in common])
            iqm, lo, hi = iqm_interval(mat, reps=st.reps, confidence=st.conf)
            details["iqm"][name][n] = {"iqm": iqm, "lo": lo, "hi": hi, "seeds": common}
        results["friedman"][name] = {}
        for group in FRIEDMAN_SETS:
            if all(g in hit for g in group):
                results["friedman"][name][",".join(group)] = friedman_p(hit, group)
        if len(present) >= 3:
            details["nemenyi"][name] = {"agents": present, "p": nemenyi(hit, present)}

    # -- attacked -------------------------------------------------------------------------
    for sigma in (cfg.attacked.sigmas if "attacked" in cfg.parts else []):
        key = f"attacked:sigma={float(sigma):g}"
        for n, per_seed in flights.get(key, {}).items():
            results["attacked"].setdefault(n, {})[f"{float(sigma):g}"] = _mean(
                r["hit"] for r in per_seed.values())
            details["attacked"].setdefault(n, {})[f"{float(sigma):g}"] = st.summary(
                {s: r["hit"] for s, r in per_seed.items()})

    (out_dir / "results.json").write_text(json.dumps(_no_nan(results), indent=2, allow_nan=False))
    (out_dir / "details.json").write_text(json.dumps(_no_nan(details), indent=2, allow_nan=False))
    figures = write_figures(cfg, out_dir, names, results, details, flights, training)
    ceiling = ceiling_figure(results["ceiling"], out_dir / "ceiling.png")
    if ceiling:
        figures["ceiling"] = ceiling
    planner = next((a.planner for a in agents if a.planner is not None), None)
    (out_dir / "REPORT.md").write_text(_markdown(cfg, results, details, figures, overrides,
                                                 planner))
    return results


# -- REPORT.md ------------------------------------------------------------------------------
def _markdown(cfg, results, details, figures, overrides, planner=None) -> str:
    cmd = "python -m uav_torchrl.evaluate " + " ".join(overrides)
    L: list[str] = []
    add = L.append
    add("# Evaluation report: the paper's Section 4 beside ours\n")
    add(f"Generated by `{cmd.strip()}` at commit `{results['commit']}`. Every number below is "
        "regenerated by that command (add `parts=[table1]`, `parts=[table2]`, `parts=[sweeps]` "
        "or `parts=[attacked]` to run one part; `force=true` to fly again).\n")
    add(f"Seeds per agent: {', '.join(f'{n}: {s}' for n, s in results['seeds'].items())}. "
        f"Intervals: {100 * cfg.stats.confidence:.0f} % stratified-bootstrap intervals of the "
        "interquartile mean over seeds (rliable), shown as `mean [lo, hi] (n seeds)` in %; one "
        "seed has no interval. Paired worlds: world i of every evaluation is deployed from seed "
        f"{cfg.world_seed} + i alone, so every agent flies the very same worlds; disturbances "
        f"are seeded with {cfg.noise_seed}.\n")
    worlds = details["training_worlds"]
    if worlds:
        add("Training runs (the learning and exploiting rows of Table 1, read from each run's "
            "`config.yaml`): " + worlds_line(
                {n: {s: LearningWorld(tuple(v["learning"]), tuple(
                    (k, tuple(r)) for k, r in v.get("ranges", {}).items())) for s, v in w.items()}
                 for n, w in worlds.items()},
                [tuple(v["exploiting"]) for w in worlds.values() for v in w.values()]) + "\n")
    if HEURISTIC in results["seeds"]:
        add("The hand-written reactive controller (`uav_torchrl.controllers.heuristic_policy`, "
            "reading only the observation) is the row `heuristic`: the baseline a learner must beat.\n")
    if planner is not None:
        add("The planner that knows the world (`uav_torchrl.planners.MPPIPlanner`, reading the "
            "true state) is the row `planner`: the task's ceiling (its section below).\n")

    # Table 1 (the fresh flights alone when no agent has a training run)
    if results["table1"] or details["fresh"]:
        add("## Table 1 — hit / crash / lost (Experiment I)\n")
    if results["table1"]:
        add(f"Learning stage: the last {cfg.table1.learning_window} learning episodes of each training run's "
            "`metrics.csv`; exploiting stage: all its exploiting episodes. The controller and the planner have no "
            f"training run: their rows are fresh flights on {cfg.table1.worlds} paired worlds, clean (learning "
            "column) and with the exploiting disturbances (exploiting column).\n")
        add("| agent | stage | hit % | crash % | lost % | paper hit / crash / lost % |")
        add("| --- | --- | --- | --- | --- | --- |")
        for n, stages in results["table1"].items():
            for stage in ("learning", "exploiting"):
                if stage not in stages:
                    continue
                d = details["table1"][n][stage]
                pp = paper.TABLE1.get(n, {}).get(stage)
                ptxt = " / ".join(_pct(pp[k]) for k in _OUTCOMES) if pp else ""
                add(f"| {n} | {stage} | {_fmt(d['hit'])} | {_fmt(d['crash'])} | "
                    f"{_fmt(d['lost'])} | {ptxt} |")
        add("")
    if details["fresh"]:
        add(f"Fresh exploiting evaluation: {cfg.table1.worlds} paired worlds, deterministic "
            f"policy, disturbances {list(cfg.table1.disturbance)} (sigma_xdot, sigma_ydot in "
            "m/s, sigma_psidot in deg/s); and the same worlds clean.\n")
        add("| agent | disturbed hit % | disturbed crash % | disturbed lost % | clean hit % |")
        add("| --- | --- | --- | --- | --- |")
        for n, d in details["fresh"].items():
            e, c = d.get("exploiting", {}), d.get("clean", {})
            add(f"| {n} | {_fmt(e.get('hit'))} | {_fmt(e.get('crash'))} | "
                f"{_fmt(e.get('lost'))} | {_fmt(c.get('hit'))} |")
        add("")
    for key in ("fig7", "table1"):
        if key in figures:
            add(f"![{key}]({figures[key]})\n")

    # Table 2
    if results["table2"]:
        t = cfg.table2
        add("## Table 2 — one fixed scenario (Experiment II)\n")
        add(f"Start {list(t.start)}, target {list(t.target)}, {t.num_threats} threats drawn once "
            f"from layout seed {t.layout_seed} (moving share {t.moving_fraction}), heading "
            f"towards the target, disturbances {list(t.disturbance)}. Mean over seeds; "
            "per seed in `details.json`.\n")
        add("| agent | outcome (seeds) | flight time s | path length m | paper time s | paper path m |")
        add("| --- | --- | --- | --- | --- | --- |")
        for n, r in results["table2"].items():
            per = details["table2"][n]
            outs = ", ".join(f"s{s}: {v['outcome']}" for s, v in per.items())
            pp = paper.TABLE2.get(n, {})
            add(f"| {n} | {outs} | {r['flight_time_s']:.1f} | {r['path_length_m']:.1f} | "
                f"{pp.get('flight_time_s', '')} | {pp.get('path_length_m', '')} |")
        add("")
        if "fig8" in figures:
            add(f"![Figure 8]({figures['fig8']})\n")

    # Sweeps
    titles = {"density": "Figure 10 — threat density", "moving": "Figure 11 — moving-threat "
              "proportion (speeds U(5, 10) m/s)", "noise": "Figure 12 — motion noise sigma_x = sigma_y"}
    for name, data in results["sweeps"].items():
        add(f"## {titles[name]} (Experiment III)\n")
        add(f"{cfg.sweeps.worlds} paired worlds per point; hit rate in %. Paper: the values its "
            "text states (read from the text; the figures give no other number).\n")
        add("| agent | " + " | ".join(f"{v:g}" for v in data["values"]) + " | IQM over points |")
        add("| --- " * (len(data["values"]) + 2) + "|")
        for n in data["hit"]:
            cells = [_fmt(s) for s in details["sweeps"][name][n]]
            q = details["iqm"][name][n]
            add(f"| {n} | " + " | ".join(cells) + f" | {_pct(q['iqm'])} [{_pct(q['lo'])}, "
                f"{_pct(q['hi'])}] |")
        for n in paper.PAPER_AGENTS:
            row = [paper.SWEEP_TEXT.get(name, {}).get(v, {}).get(n) for v in data["values"]]
            if any(r is not None for r in row):
                add(f"| paper {n} | " + " | ".join(_pct(r) if r is not None else "" for r in row)
                    + " | |")
        add("")
        if name in figures:
            add(f"![{name}]({figures[name]})\n")

    # Table 3
    if results["friedman"]:
        add("## Table 3 — Friedman tests\n")
        add("As the paper: blocks are the sweep points, treatments the agents, data each agent's "
            "hit rate per point (mean over seeds). Pairs by `pingouin.friedman` (SciPy's test "
            "needs three samples), three agents by `scipy.stats.friedmanchisquare`.\n")
        add("| sweep | test | ours p | paper p | smallest p possible with our points |")
        add("| --- | --- | --- | --- | --- |")
        for name, tests in results["friedman"].items():
            npts = len(results["sweeps"][name]["values"])
            for pair, p in tests.items():
                k = len(pair.split(","))
                add(f"| {name} | {pair} | {_p(p)} | {_p(paper.TABLE3[name].get(pair))} | "
                    f"{_p(min_friedman_p(npts, k))} |")
        add("")
        add("The paper's p-values are exactly the smallest a Friedman test can give when one "
            "agent is ahead at every point: 0.0016 = P(chi2_1 >= 10) (10 points), 9.1112e-04 = "
            "P(chi2_1 >= 11) (11 points), 0.0082 = P(chi2_1 >= 7) (7 points), and for three "
            "agents exp(-n) (4.54e-05 = exp(-10), 1.67e-05 = exp(-11), 9.12e-04 = exp(-7)). So "
            "its density and moving sweeps had 10 and 11 points, not the 5 and 6 of our grid; "
            "with our points the smallest p is in the last column.\n")
        if details["nemenyi"]:
            add("Post-hoc (Nemenyi after Friedman, scikit-posthocs), all agents, p-values:\n")
            for name, d in details["nemenyi"].items():
                ag = d["agents"]
                add(f"**{name}**\n")
                add("| | " + " | ".join(ag) + " |")
                add("| --- " * (len(ag) + 1) + "|")
                for a in ag:
                    add(f"| {a} | " + " | ".join(_p(d['p'][a][b]) for b in ag) + " |")
                add("")

    # attacked
    if "attacked" in cfg.parts and not results["attacked"]:
        add("## Attacked evaluation (not in the paper)\n")
        add("No agent could be attacked: the attack needs each agent's target critic, which "
            "exported policy files do not hold; it is read from the critic file beside the policy "
            "(`seed<k>.critic.pt`), else the run's `critic.pt`, else its "
            "`checkpoints/last.pt`, and this policy set has none of them.\n")
    if results["attacked"]:
        a = cfg.attacked
        add("## Attacked evaluation (not in the paper)\n")
        add(f"Each agent flown on {a.worlds} paired worlds under the adversarial observation "
            f"attack of Algorithm 2 (N_a = {a.num_candidates}, from the first step of every "
            "episode), with its own target critic Q' from the critic file beside its policy "
            "(`seed<k>.critic.pt`), else its run's `critic.pt`, else its run's "
            "`checkpoints/last.pt` (exported policy files hold the actor only). The controller "
            f"has no critic: it is attacked with the critic of `{a.heuristic_critic}` (its "
            "lowest seed), a transfer attack. Agents without a critic have no row.\n")
        sig = sorted({s for r in results["attacked"].values() for s in r}, key=float)
        add("| agent | " + " | ".join(f"sigma_s = {s}" for s in sig) + " |")
        add("| --- " * (len(sig) + 1) + "|")
        for n, row in results["attacked"].items():
            add(f"| {n} | " + " | ".join(_fmt(details["attacked"][n].get(s, {})) for s in sig) + " |")
        add("")
        if "attacked" in figures:
            add(f"![attacked]({figures['attacked']})\n")

    if planner is not None and results["ceiling"]:
        L.extend(ceiling_markdown(results["ceiling"], planner))
        if "ceiling" in figures:
            add(f"![ceiling]({figures['ceiling']})\n")

    add("## Where the paper's claims hold in our world\n")
    L.extend(_claims(results, details) or ["No claim could be checked: the paper's agents are "
                                           "missing from this evaluation."])
    add("")
    return "\n".join(L) + "\n"


def _claims(results, details) -> list[str]:
    """Plain statements, with numbers, of each paper claim that this evaluation can check."""
    out = []
    R, B, C = paper.PAPER_AGENTS
    t1 = results["table1"]
    for stage in ("learning", "exploiting"):
        have = [n for n in (R, B, C) if stage in t1.get(n, {})]
        if len(have) == 3 and _known(*(t1[n][stage]["hit"] for n in have)):
            h = {n: t1[n][stage]["hit"] for n in have}
            holds = h[R] > h[B] > h[C]
            out.append(f"- Table 1, {stage} stage, hit ordering Robust-DDPG > DDPG > DQN: "
                       f"{'holds' if holds else 'does NOT hold'} "
                       f"({', '.join(f'{n} {100 * v:.1f} %' for n, v in h.items())}).")
    if all("learning" in t1.get(n, {}) and "exploiting" in t1.get(n, {}) and
           _known(t1[n]["learning"]["hit"], t1[n]["exploiting"]["hit"]) for n in (R, B, C)):
        drop = {n: t1[n]["learning"]["hit"] - t1[n]["exploiting"]["hit"] for n in (R, B, C)}
        holds = drop[R] < min(drop[B], drop[C])
        out.append(f"- Table 1, Robust-DDPG loses the least hit rate from learning to "
                   f"exploiting: {'holds' if holds else 'does NOT hold'} (drops "
                   f"{', '.join(f'{n} {100 * v:.1f} points' for n, v in drop.items())}).")
    t2 = results["table2"]
    if all(n in t2 for n in (R, B, C)):
        hits = all(t2[n]["outcome"] == "hit" for n in (R, B, C))
        best = (t2[R]["flight_time_s"] <= min(t2[B]["flight_time_s"], t2[C]["flight_time_s"]) and
                t2[R]["path_length_m"] <= min(t2[B]["path_length_m"], t2[C]["path_length_m"]))
        out.append(f"- Table 2, Robust-DDPG has the shortest flight time and path: "
                   f"{'holds' if hits and best else 'does NOT hold'} ("
                   + ", ".join(f"{n} {t2[n]['outcome']} {t2[n]['flight_time_s']:.1f} s "
                               f"{t2[n]['path_length_m']:.1f} m" for n in (R, B, C)) + ").")
    for name, data in results["sweeps"].items():
        h = data["hit"]
        if all(n in h for n in (R, B, C)):
            last = {n: h[n][-1] for n in (R, B, C)}
            decline = {n: h[n][0] - h[n][-1] for n in (R, B, C)}
            top = last[R] > max(last[B], last[C])
            slow = decline[R] < min(decline[B], decline[C])
            out.append(f"- {name} sweep, Robust-DDPG highest at the hardest point "
                       f"({data['values'][-1]:g}): {'holds' if top else 'does NOT hold'} ("
                       + ", ".join(f"{n} {100 * v:.1f} %" for n, v in last.items())
                       + f"); smallest decline: {'holds' if slow else 'does NOT hold'} ("
                       + ", ".join(f"{n} {100 * v:.1f} points" for n, v in decline.items()) + ").")
        for pair, p in results["friedman"].get(name, {}).items():
            # the paper's claim is Robust-DDPG significantly *better*: a significant test
            # with another agent ahead does not support it
            sig = (not math.isnan(p)) and p < 0.05
            agents = pair.split(",")
            mean = {n: sum(h[n]) / len(h[n]) for n in agents if h.get(n)}
            ahead = (R in mean and len(mean) == len(agents)
                     and all(mean[R] > mean[n] for n in agents if n != R))
            best = max(mean, key=mean.get, default=R)
            why = f", but {best} is ahead" if sig and best != R else ""
            out.append(f"- {name} sweep, Friedman({pair}) significant at 0.05 with Robust-DDPG "
                       f"ahead: {'holds' if sig and ahead else 'does NOT hold'} (p = {_p(p)}"
                       f"{why}; mean hit over the points "
                       + ", ".join(f"{n} {100 * v:.1f} %" for n, v in mean.items()) + ").")
    att = results["attacked"]
    if R in att and B in att:
        common = sorted(set(att[R]) & set(att[B]), key=float)
        if common:
            s = common[-1]
            holds = att[R][s] > att[B][s]
            out.append(f"- Robustness (not a paper claim, its premise): Robust-DDPG above DDPG "
                       f"under the attack at sigma_s = {s}: {'holds' if holds else 'does NOT hold'}"
                       f" ({100 * att[R][s]:.1f} % vs {100 * att[B][s]:.1f} %).")
    if HEURISTIC in results["sweeps"].get("density", {}).get("hit", {}):
        h = results["sweeps"]["density"]["hit"]
        beaten = [n for n in h if n != HEURISTIC and
                  np.mean(h[n]) > np.mean(h[HEURISTIC])]
        out.append(f"- Learners above the hand-written controller on the density sweep (mean "
                   f"over points, controller {100 * np.mean(h[HEURISTIC]):.1f} %): "
                   f"{', '.join(beaten) if beaten else 'none'}.")
    return out
