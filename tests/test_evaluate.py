"""`python -m uav_torchrl.evaluate`: paired worlds, the policy set, the controller on the
observation, the statistics, the cache, results.json's schema and the attacked evaluation."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from uav_torchrl.controllers import heuristic_policy, observation_heuristic
from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv, deploy_from_seeds
from uav_torchrl.pipeline import register_configs, train
from uav_torchrl.pipeline.flights import fly_policy

pytest.importorskip("rliable", reason="the eval extra is missing: pip install -e '.[eval]'")

from uav_torchrl.evaluate import app, evaluate, stats, work_units  # noqa: E402
from uav_torchrl.evaluate.agents import (  # noqa: E402
    EvalAgent,
    discover_agents,
    heuristic_agent,
    pattern_regex,
)

CONF = Path(__file__).resolve().parent.parent / "conf"
register_configs()
SMALL = UAVWorldConfig(num_threats=4, max_steps=40, check_actions=False)

#: A tiny evaluation: 4-threat worlds of 40 steps, 3 worlds per point, one value per sweep.
TINY = [
    "world={num_threats: 4, max_steps: 40}", "table1.worlds=3", "sweeps.worlds=3",
    "attacked.worlds=3", "table2.num_threats=4", "sweeps.density.values=[0.1,0.2]",
    "sweeps.moving.values=[0.0]", "sweeps.noise.values=[0.0]", "attacked.sigmas=[0.5]",
    "stats.bootstrap_reps=50", "planner=null",
]
#: A small planner for the tiny worlds (its own row in the tests that ask for it).
TINY_PLANNER = "planner={samples: 8, horizon: 5, compile: false}"


def _eval_cfg(root: Path, *overrides: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="evaluate", overrides=[f"root={root}", *TINY, *overrides])


@pytest.fixture(scope="module")
def policy_root(tmp_path_factory) -> Path:
    """Two tiny training runs laid out as a shared directory: runs/<exp>/seed0 (metrics,
    checkpoint; critic.pt for ddpg, none for dqn, as a run from before critic.pt) and
    policies/<exp>/seed0.pt (without a critic beside it)."""
    root = tmp_path_factory.mktemp("shared")
    fast = ["env.world.num_threats=4", "env.world.max_steps=40", "trainer.learning_episodes=3",
            "trainer.exploiting_episodes=2", "trainer.progress=false", "algo.batch_size=16",
            "algo.learning_starts=16"]
    for name in ("ddpg", "dqn"):
        run = root / "runs" / name / "seed0"
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
            cfg = compose(config_name="config",
                          overrides=[f"+experiment={name}", *fast, f"output_dir={run}"])
        train(cfg)
        if name == "dqn":
            (run / "critic.pt").unlink()
        (root / "policies" / name).mkdir(parents=True)
        shutil.copy(run / "policy.pt", root / "policies" / name / "seed0.pt")
    return root


# -- paired worlds and the controller --------------------------------------------------------
def test_every_policy_starts_from_the_same_paired_worlds():
    worlds = deploy_from_seeds(range(50, 54), SMALL)
    first: dict[float, dict] = {}

    def recorder(a_phi: float):
        def policy(td):
            first.setdefault(a_phi, {k: td[k].clone() for k in ("position", "target", "ranges")})
            td.set("action", torch.tensor([0.3, a_phi]).expand(td.batch_size[0], 2).clone())
            return td
        return policy

    fly_policy(recorder(-1.0), SMALL, seed=1, scenarios=worlds)
    fly_policy(recorder(1.0), SMALL, seed=2, scenarios=worlds)
    for a_phi in (-1.0, 1.0):
        assert torch.equal(first[a_phi]["position"], worlds["position"])
        assert torch.equal(first[a_phi]["target"], worlds["target"])
    assert torch.equal(first[-1.0]["ranges"], first[1.0]["ranges"])


def test_fly_policy_refuses_a_world_count_that_is_not_the_scenarios():
    worlds = deploy_from_seeds(range(3), SMALL)
    with pytest.raises(ValueError, match="num_worlds=5"):
        fly_policy(lambda td: td, SMALL, num_worlds=5, seed=0, scenarios=worlds)


def test_controller_on_the_observation_acts_as_the_controller_on_the_raw_state():

    env = UAVWorldEnv(SMALL, batch_size=16, seed=3)
    td = env.reset()
    for _ in range(5):
        td = env.step(td.set("action", env.action_spec.rand()))["next"]
    raw = heuristic_policy(env)(td.clone())["action"]
    obs = observation_heuristic(SMALL)(td.clone())["action"]
    torch.testing.assert_close(obs, raw, atol=1e-5, rtol=0)
    # the attack calls the actor on [B, n] candidates
    stacked = td.select("observation").unsqueeze(1).expand(16, 3).clone()
    out = observation_heuristic(SMALL)(stacked)["action"]
    assert out.shape == (16, 3, 2)
    torch.testing.assert_close(out[:, 2], raw, atol=1e-5, rtol=0)


# -- the policy set ----------------------------------------------------------------------------
def test_discovery_takes_every_seed_and_warns_about_a_missing_experiment(tmp_path, caplog):
    src = next((Path(__file__).parent.parent / "outputs/reference/learning/policies").glob("*.pt"))
    for seed in (2, 0):
        (tmp_path / "policies" / "ddpg").mkdir(parents=True, exist_ok=True)
        shutil.copy(src, tmp_path / "policies" / "ddpg" / f"seed{seed}.pt")
    (tmp_path / "runs" / "ddpg" / "seed2").mkdir(parents=True)
    with caplog.at_level(logging.WARNING):
        agents = discover_agents({"ddpg": "ddpg", "sac": "sac"},
                                 f"{tmp_path}/policies/{{experiment}}/seed{{seed}}.pt",
                                 f"{tmp_path}/runs/{{experiment}}/seed{{seed}}")
    assert [(a.name, a.seed) for a in agents] == [("ddpg", 0), ("ddpg", 2)]
    assert agents[0].run_dir is None and agents[1].run_dir == tmp_path / "runs" / "ddpg" / "seed2"
    assert "experiment sac: no policy file matches" in caplog.text


def test_a_policy_pattern_needs_a_seed_placeholder():
    with pytest.raises(ValueError, match="policies='p/{experiment}.pt'"):
        pattern_regex("p/{experiment}.pt", "ddpg")


# -- statistics --------------------------------------------------------------------------------
@pytest.mark.parametrize("points, paper_p", [(10, 0.0016), (11, 9.1112e-04), (7, 0.0082)])
def test_friedman_of_a_pair_ahead_at_every_point_gives_the_papers_table3(points, paper_p):
    a = [0.9 - 0.05 * i for i in range(points)]
    rates = {"robust_ddpg": a, "ddpg": [x - 0.1 for x in a], "dqn": [x - 0.2 for x in a]}
    # the paper prints 0.0016 and 0.0082 to two significant figures
    assert stats.friedman_p(rates, ("robust_ddpg", "ddpg")) == pytest.approx(paper_p, rel=0.03)
    three = stats.friedman_p(rates, ("robust_ddpg", "ddpg", "dqn"))
    assert three == pytest.approx(torch.exp(torch.tensor(-float(points))).item(), rel=1e-6)
    assert stats.min_friedman_p(points, 2) == pytest.approx(paper_p, rel=0.03)


def test_friedman_of_tied_agents_is_undefined_and_a_missing_agent_is_named():
    assert stats.friedman_p({"a": [0.5, 0.6], "b": [0.5, 0.6]}, ("a", "b")) != \
        stats.friedman_p({"a": [0.5, 0.6], "b": [0.5, 0.6]}, ("a", "b"))  # nan
    with pytest.raises(KeyError, match="dqn"):
        stats.friedman_p({"a": [0.5]}, ("a", "dqn"))


def test_nemenyi_is_symmetric_and_separates_a_consistent_order():
    a = [0.9 - 0.05 * i for i in range(10)]
    p = stats.nemenyi({"x": a, "y": [v - 0.1 for v in a], "z": [v - 0.2 for v in a]}, ("x", "y", "z"))
    assert p["x"]["z"] == pytest.approx(p["z"]["x"]) and p["x"]["x"] == pytest.approx(1.0)
    assert p["x"]["z"] < 0.05 < p["x"]["y"]


def test_iqm_interval_over_seeds():
    # the interquartile mean of 4 seeds is the mean of the middle two (the mean would be 0.375)
    iqm, lo, hi = stats.iqm_interval(torch.tensor([[0.0], [0.2], [0.3], [1.0]]).numpy(),
                                     reps=200, confidence=0.95)
    assert iqm == pytest.approx(0.25)
    assert lo <= iqm <= hi and hi - lo > 0
    assert stats.iqm_interval(torch.tensor([[0.7]]).numpy(), reps=50, confidence=0.95) == \
        pytest.approx((0.7, 0.7, 0.7))


def test_iqm_interval_is_the_same_for_the_same_seed_and_leaves_numpys_global_state_alone():
    """rliable 1.2 resamples from the global np.random whatever random_state it is given: the
    interval must still follow ``seed`` alone, so a regenerated report repeats its numbers."""
    import numpy as np

    scores = np.random.RandomState(1).rand(3, 6)
    np.random.seed(123)
    state = np.random.get_state()
    first = stats.iqm_interval(scores, reps=300, confidence=0.95)
    assert np.random.get_state()[1].tolist() == state[1].tolist()
    np.random.rand(7)  # another global state before the second call
    assert stats.iqm_interval(scores, reps=300, confidence=0.95) == first
    assert stats.iqm_interval(scores, reps=300, confidence=0.95, seed=1) != first


# -- Table 1 from the training runs ------------------------------------------------------------
def test_table1_reads_the_last_learning_window_and_every_exploiting_episode(tmp_path):
    rows = ["episode,stage,outcome,ret,length,path_length,flight_time,epsilon,world"]
    outcomes = ["crash"] * 6 + ["hit"] * 4 + ["lost", "hit", "crash"]
    for i, o in enumerate(outcomes):
        rows.append(f"{i + 1},{'learning' if i < 10 else 'exploiting'},{o},0,1,1,0.1,0,0")
    (tmp_path / "metrics.csv").write_text("\n".join(rows) + "\n")
    m = app.read_training_metrics(tmp_path, window=5)
    assert m["learning"] == {"hit": pytest.approx(0.8), "crash": pytest.approx(0.2), "lost": 0.0,
                             "episodes": 5}
    assert m["exploiting"]["lost"] == pytest.approx(1 / 3) and m["exploiting"]["episodes"] == 3
    assert m["learning_episodes"] == 10
    assert m["learning_sigma"] == (0.0, 0.0, 0.0)  # no config.yaml: the schema's clean world


# -- the cache ---------------------------------------------------------------------------------
def _unit(**kw) -> work_units.Unit:
    fields = {k: list(v) if isinstance(v, tuple) else v
              for k, v in __import__("dataclasses").asdict(SMALL).items()}
    return work_units.Unit("sweep", "x", fields, worlds=2, world_seed=5, noise_seed=1,
                      disturbance=(0.0, 0.0, 0.0), **kw)


def test_a_finished_unit_is_read_back_and_forced_or_changed_ones_fly_again(tmp_path, monkeypatch):
    agent = heuristic_agent()
    first = work_units.run_unit(_unit(), agent, tmp_path)
    assert len(list(tmp_path.glob("*.json"))) == 1

    def no_flight(*a, **k):
        raise AssertionError("flew a cached unit")

    monkeypatch.setattr(work_units, "fly_policy", no_flight)
    assert work_units.run_unit(_unit(), agent, tmp_path) == first
    with pytest.raises(AssertionError, match="flew a cached unit"):
        work_units.run_unit(_unit(), agent, tmp_path, force=True)
    with pytest.raises(AssertionError, match="flew a cached unit"):
        work_units.run_unit(dataclasses_replace(_unit(), worlds=3), agent, tmp_path)


def dataclasses_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_the_cache_key_follows_the_policy_file(tmp_path):
    src = next((Path(__file__).parent.parent / "outputs/reference/learning/policies").glob("*.pt"))
    a, b = tmp_path / "a.pt", tmp_path / "b.pt"
    shutil.copy(src, a)
    b.write_bytes(src.read_bytes() + b"\0")
    u = _unit()
    assert work_units.unit_key(u, EvalAgent("x", 0, a), None) != work_units.unit_key(u, EvalAgent("x", 0, b), None)
    assert work_units.unit_key(u, EvalAgent("x", 0, a), None) == work_units.unit_key(u, EvalAgent("x", 0, a), None)


def _run_without_training(run: Path, policy: Path) -> None:
    """A run directory as training leaves it (config.yaml, checkpoint, policy.pt, critic.pt),
    with untrained networks whose target critic differs from the online one."""
    from omegaconf import OmegaConf

    from uav_torchrl.pipeline import export, resolve_config
    from uav_torchrl.pipeline.agent import build_agent
    from uav_torchrl.pipeline.checkpoint import RUN_FORMAT, save_checkpoint
    from uav_torchrl.pipeline.config import world_config

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = resolve_config(compose(config_name="config", overrides=["+experiment=ddpg"]))
    world = world_config(cfg)
    agent = build_agent(cfg, world.observation_size,
                        UAVWorldEnv(world, batch_size=1, seed=0).action_spec_unbatched, seed=0)
    for w in agent.loss.target_value_network_params.data.values(True, True):
        w.add_(0.3 * torch.randn_like(w))
    run.mkdir()
    OmegaConf.save(cfg, run / "config.yaml")
    save_checkpoint(run / "checkpoints", {"format": RUN_FORMAT, "loss": agent.loss.state_dict()})
    kw = dict(algorithm=cfg.algo.name, network=cfg.network, world=cfg.env.world)
    export.export_critic(run / "critic.pt", agent.loss, **kw)
    policy.parent.mkdir()
    export.export_policy(policy, agent.actor, **kw)


@pytest.mark.filterwarnings("ignore:No target network updater")
def test_the_critic_file_comes_before_the_checkpoint_and_keys_the_cache(tmp_path):
    from uav_torchrl.transforms.target_critic import TargetCritic

    run, policy = tmp_path / "run", tmp_path / "policies/seed0.pt"
    _run_without_training(run, policy)
    agent = EvalAgent("ddpg", 0, policy, run)
    world = agent.world(SMALL)
    attacked = dataclasses_replace(_unit(), kind="attacked",
                                   attack={"sigma": 0.5, "num_candidates": 5})
    ckpt = run / "checkpoints/last.pt"
    # the run's critic.pt before its checkpoint: the same Q' without reading the checkpoint
    assert agent.critic_path == run / "critic.pt"
    td = TensorDict({"observation": torch.randn(32, world.observation_size),
                     "action": torch.rand(32, 2) * 2 - 1}, [32])
    from_file = agent.critic(world)
    assert not isinstance(from_file, TargetCritic)
    with torch.no_grad():
        q_file = from_file(td.clone())["state_action_value"]
    key_run_file = work_units.unit_key(attacked, agent, agent)
    (run / "critic.pt").rename(tmp_path / "critic.pt")
    assert agent.critic_path == ckpt
    from_ckpt = agent.critic(world)
    assert isinstance(from_ckpt, TargetCritic)
    with torch.no_grad():
        assert torch.equal(from_ckpt(td.clone())["state_action_value"], q_file)
    assert work_units.unit_key(attacked, agent, agent) != key_run_file
    # the critic beside the policy comes first, and the checkpoint is then not read
    companion = tmp_path / "policies/seed0.critic.pt"
    (tmp_path / "critic.pt").rename(companion)
    ckpt.write_bytes(b"damaged")
    assert agent.critic_path == companion
    assert not isinstance(agent.critic(world), TargetCritic)
    other = "paper" if world.observation_encoding == "relative" else "relative"
    with pytest.raises(ValueError, match=r"seed0\.critic\.pt: a critic of \d+ observations"):
        agent.critic(dataclasses_replace(world, observation_encoding=other))
    assert work_units.unit_key(attacked, agent, agent) == key_run_file  # same file, same key
    companion.write_bytes(companion.read_bytes() + b"\0")
    assert work_units.unit_key(attacked, agent, agent) != key_run_file
    # no critic anywhere
    companion.unlink()
    ckpt.unlink()
    assert agent.critic_path is None and agent.critic(world) is None


# -- the whole evaluation (tiny worlds; seconds each, marked slow) ----------------------------
def test_bad_config_values_are_named(tmp_path):
    with pytest.raises(app.EvalConfigError, match="sweeps.worlds=0"):
        evaluate(_eval_cfg(tmp_path, "sweeps.worlds=0"))
    with pytest.raises(app.EvalConfigError, match="'tabel1'"):
        evaluate(_eval_cfg(tmp_path, "parts=[tabel1]"))
    with pytest.raises(app.EvalConfigError, match="num_threats"):
        evaluate(_eval_cfg(tmp_path, "world={num_threats: -1}"))


@pytest.mark.slow
def test_results_have_the_documented_schema_and_a_rerun_is_a_no_op(policy_root, tmp_path, monkeypatch):
    cfg = _eval_cfg(policy_root, f"out_dir={tmp_path}", "parts=[table1,table2,sweeps]")
    res = evaluate(cfg)
    r = json.loads((tmp_path / "results.json").read_text())
    assert set(r) == {"table1", "table2", "sweeps", "friedman", "attacked", "ceiling", "seeds",
                      "commit"}
    assert r["ceiling"] == []  # no planner row, no ceiling
    assert set(r["table1"]) == {"ddpg", "dqn", "heuristic"}
    for algo in r["table1"].values():
        assert set(algo) == {"learning", "exploiting"}
        for stage in algo.values():
            assert set(stage) == {"hit", "crash", "lost"}
            assert sum(stage.values()) == pytest.approx(1.0) and all(0 <= v <= 1 for v in stage.values())
    assert set(r["table2"]["ddpg"]) == {"flight_time_s", "path_length_m", "outcome"}
    assert set(r["sweeps"]) == {"density", "moving", "noise"}
    assert r["sweeps"]["density"]["values"] == [0.1, 0.2]
    assert set(r["sweeps"]["density"]["hit"]) == {"ddpg", "dqn", "heuristic"}
    assert len(r["sweeps"]["density"]["hit"]["dqn"]) == 2
    assert r["seeds"] == {"ddpg": [0], "dqn": [0], "heuristic": [0]}
    assert r["commit"]
    report = (tmp_path / "REPORT.md").read_text()
    assert "## Table 1" in report and "## Table 2" in report and "Figure 10" in report
    assert "python -m uav_torchrl.evaluate" in report and r["commit"] in report
    for png in ("fig7_learning_curves.png", "fig8_trajectories.png", "fig10_density.png",
                "fig11_moving.png", "fig12_noise.png", "table1_rates.png"):
        assert (tmp_path / png).stat().st_size > 1000, png
    assert not res.skipped

    monkeypatch.setattr(work_units, "fly_policy", lambda *a, **k: (_ for _ in ()).throw(
        AssertionError("flew again")))
    assert evaluate(cfg).skipped
    with pytest.raises(AssertionError, match="flew again"):
        evaluate(_eval_cfg(policy_root, f"out_dir={tmp_path}", "parts=[table1,table2,sweeps]",
                           "force=true"))


@pytest.mark.slow
def test_the_report_names_each_runs_learning_world_and_follows_its_config(policy_root, tmp_path):
    """Table 1's training rows say which world each run learnt in (its config.yaml), and an
    edited config.yaml makes the finished evaluation stale."""
    root = tmp_path / "root"
    shutil.copytree(policy_root, root)
    cfg = _eval_cfg(root, f"out_dir={tmp_path / 'out'}", "parts=[table1]", "heuristic=false")
    evaluate(cfg)
    report = (tmp_path / "out/REPORT.md").read_text()
    assert "Learning world clean (the paper's protocol); exploiting stage disturbed" in report
    config = root / "runs/ddpg/seed0/config.yaml"
    text = config.read_text()
    assert "sigma_xdot: 0.0" in text
    config.write_text(text.replace("sigma_xdot: 0.0", "sigma_xdot: 15.0"))
    res = evaluate(cfg)
    assert not res.skipped
    report = (tmp_path / "out/REPORT.md").read_text()
    assert "**Learning world disturbed**" in report and "dqn: clean; ddpg: σ = 15 / 0 / 0°." in report
    worlds = json.loads((tmp_path / "out/details.json").read_text())["training_worlds"]
    assert worlds["ddpg"]["0"] == {"learning": [15.0, 0.0, 0.0], "exploiting": [10.0, 10.0, 5.0],
                                   "ranges": {}}
    # a randomised learning world is named with its ranges
    text = config.read_text()
    assert "threat_density_range: null" in text
    config.write_text(text.replace("threat_density_range: null", "threat_density_range: [0.1, 0.5]"))
    evaluate(cfg)
    report = (tmp_path / "out/REPORT.md").read_text()
    assert "ddpg: σ = 15 / 0 / 0°, randomised worlds (density U(0.1, 0.5))." in report
    worlds = json.loads((tmp_path / "out/details.json").read_text())["training_worlds"]
    assert worlds["ddpg"]["0"]["ranges"] == {"threat_density_range": [0.1, 0.5]}


def test_policies_without_training_runs_keep_their_fresh_table(policy_root, tmp_path):
    """Policy files alone (no runs/): Table 1 has no training rows, and the fresh flights on
    the paired worlds are still reported."""
    root = tmp_path / "root"
    shutil.copytree(policy_root / "policies", root / "policies")
    cfg = _eval_cfg(root, f"out_dir={tmp_path / 'out'}", "parts=[table1]", "heuristic=false",
                    "~experiments.dqn")
    res = evaluate(cfg).results
    assert res["table1"] == {}
    report = (tmp_path / "out/REPORT.md").read_text()
    fresh = json.loads((tmp_path / "out/details.json").read_text())["fresh"]["ddpg"]
    assert "Fresh exploiting evaluation" in report
    row = next(line for line in report.splitlines() if line.startswith("| ddpg |"))
    assert f"{100 * fresh['exploiting']['hit']['mean']:.1f}" in row
    assert "row `heuristic`" not in report  # heuristic=false: no controller row to introduce


@pytest.mark.slow
def test_a_missing_experiment_leaves_its_rows_out(policy_root, tmp_path):
    cfg = _eval_cfg(policy_root, f"out_dir={tmp_path}", "parts=[sweeps]", "~experiments.dqn")
    r = evaluate(cfg).results
    assert set(r["sweeps"]["density"]["hit"]) == {"ddpg", "heuristic"}
    assert r["friedman"]["density"] == {}
    assert "is the row `heuristic`" in (tmp_path / "REPORT.md").read_text()


@pytest.mark.slow
def test_the_attack_uses_the_agents_own_critic_file_or_checkpoint(policy_root, tmp_path, monkeypatch):
    from uav_torchrl.transforms import AdversarialObservation

    seen = {}
    real = work_units.fly_policy

    def spy(policy, world, **kw):
        env = UAVWorldEnv(world, batch_size=1, seed=0)
        t = kw["transform"](env)
        seen.setdefault(world.discrete_actions, []).append(t)
        return real(policy, world, **kw)

    monkeypatch.setattr(work_units, "fly_policy", spy)
    cfg = _eval_cfg(policy_root, f"out_dir={tmp_path}", "parts=[attacked]",
                    "attacked.heuristic_critic=ddpg")
    r = evaluate(cfg).results
    assert set(r["attacked"]) == {"ddpg", "dqn", "heuristic"}
    assert all(0 <= v["0.5"] <= 1 for v in r["attacked"].values())
    for t in seen[False] + seen[True]:
        assert isinstance(t, AdversarialObservation)
        assert t.sigma == 0.5 and t.attack_from == 0 and t.num_candidates == 5
    # the ddpg agent's critic reads a continuous action, the dqn agent's its discrete one
    assert len(seen[True]) == 1 and len(seen[False]) == 2
    # ddpg (and the controller) through its run's critic.pt, dqn through its checkpoint
    from uav_torchrl.pipeline.export import TargetQ
    from uav_torchrl.transforms.target_critic import TargetCritic

    assert not any(isinstance(t.critic, TargetCritic) for t in seen[False])
    assert not isinstance(seen[True][0].critic, TargetQ)


@pytest.mark.slow
def test_the_planner_is_a_row_of_every_condition_but_the_attack(policy_root, tmp_path, caplog):
    cfg = _eval_cfg(policy_root, f"out_dir={tmp_path}", TINY_PLANNER,
                    "parts=[table1,table2,sweeps,attacked]", "attacked.heuristic_critic=ddpg")
    with caplog.at_level(logging.WARNING):
        r = evaluate(cfg).results
    assert "planner seed" not in caplog.text  # the attack is not tried on it at all
    assert "planner" in r["table1"] and "planner" in r["table2"]
    assert all("planner" in sweep["hit"] for sweep in r["sweeps"].values())
    assert "planner" not in r["attacked"] and "ddpg" in r["attacked"]
    conditions = [row["condition"] for row in r["ceiling"]]
    assert conditions[:2] == ["disturbed", "clean"] and "density=0.1" in conditions
    fresh = json.loads((tmp_path / "details.json").read_text())["fresh"]["planner"]
    for row in r["ceiling"][:2]:
        point = "exploiting" if row["condition"] == "disturbed" else "clean"
        assert row["planner"] == fresh[point]["hit"]["mean"]
        assert row["best_learner"] in ("ddpg", "dqn")
        assert row["gap_points"] == pytest.approx(100 * (row["planner"] - row["best"]))
    report = (tmp_path / "REPORT.md").read_text()
    assert "## The ceiling" in report and "8 sampled sequences x 5 steps = 40 world steps" in report
    assert (tmp_path / "ceiling.png").stat().st_size > 1000


def test_bad_planner_settings_are_named(tmp_path):
    with pytest.raises(app.EvalConfigError, match=r"planner\.horizon=0"):
        evaluate(_eval_cfg(tmp_path, "planner={samples: 8, horizon: 0}"))
    with pytest.raises(app.EvalConfigError, match="planner: unknown key 'horizn'"):
        evaluate(_eval_cfg(tmp_path, "planner={horizn: 3}"))


@pytest.mark.slow
def test_no_checkpoint_means_no_attacked_row(policy_root, tmp_path, caplog):
    cfg = _eval_cfg(policy_root, f"out_dir={tmp_path}", "parts=[attacked]",
                    f'runs="{tmp_path}/nowhere/{{experiment}}/seed{{seed}}"')
    with caplog.at_level(logging.WARNING):
        r = evaluate(cfg).results
    assert r["attacked"] == {}
    assert "no critic (critic.pt or checkpoints/last.pt)" in caplog.text
    assert "No agent could be attacked" in (tmp_path / "REPORT.md").read_text()


@pytest.mark.slow
def test_the_command_line_app_writes_the_report(policy_root, tmp_path):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "uav_torchrl.evaluate", f"root={policy_root}",
           f"out_dir={tmp_path}", *TINY, "parts=[sweeps]", "sweeps.points=[noise]", "heuristic=false"]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(__file__).parent.parent,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "REPORT.md").is_file()
    assert "sweeps.points=[noise]" in (tmp_path / "REPORT.md").read_text()
    bad = subprocess.run([*cmd, "sweeps.worlds=0"], capture_output=True, text=True,
                         cwd=Path(__file__).parent.parent, timeout=300)
    assert bad.returncode == 2 and "sweeps.worlds=0" in bad.stderr


def test_evaluation_worlds_step_eagerly_unless_asked(tmp_path):
    """Every unit is a new world config, which the compiled step would recompile for."""
    eager = app._units(_eval_cfg(tmp_path))
    assert eager and all(u.world["compile_step"] is False for u in eager)
    assert all(u.world["num_threats"] == 4 for u in eager if u.kind == "fresh")  # merged
    compiled = app._units(_eval_cfg(tmp_path, "compile_step=true"))
    assert all(u.world["compile_step"] is True for u in compiled)


@pytest.mark.parametrize("ddpg_hit, verdict", [
    ([0.98, 0.90, 0.34], "does NOT hold (p = 0.0253, but ddpg is ahead"),
    ([0.96, 0.85, 0.30], "holds (p = 0.0253;"),
])
def test_friedman_claim_needs_robust_ddpg_ahead_not_only_significance(ddpg_hit, verdict):
    """A significant Friedman test supports the paper's claim only when Robust-DDPG is the one
    ahead (here: DDPG ahead at every point, then behind at every point; same p-value)."""
    from uav_torchrl.evaluate.report import _claims

    results = {"table1": {}, "table2": {}, "attacked": {},
               "sweeps": {"density": {"values": [0.1, 0.3, 0.5],
                                      "hit": {"robust_ddpg": [0.97, 0.88, 0.32],
                                              "ddpg": ddpg_hit}}},
               "friedman": {"density": {"robust_ddpg,ddpg": 0.0253}}}
    lines = [s for s in _claims(results, {}) if "Friedman(robust_ddpg,ddpg)" in s]
    assert len(lines) == 1 and verdict in lines[0], lines
