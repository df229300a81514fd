"""The fast preset (``+settings=fast``), the update-to-data ratio and evaluation during training."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
import yaml
from _configs import CONF, compose_config, fast_overrides, resume
from tensordict import TensorDict
from torch import nn

from uav_torchrl.pipeline import load_policy, train
from uav_torchrl.pipeline.config import resolve_config
from uav_torchrl.pipeline.evaluator import (
    EVAL_FIELDS,
    EvalLog,
    EvalRow,
    ValidationWorlds,
    first_reaching,
    read_eval_csv,
)
from uav_torchrl.pipeline.export import load_critic
from uav_torchrl.pipeline.factories import make_pipeline
from uav_torchrl.pipeline.validation import ConfigError
from uav_torchrl.trainers import DelayedLearning

EXPERIMENTS = sorted(p.stem for p in (CONF / "experiment").glob("*.yaml"))

#: The fast preset on a small world: 6 worlds per step, an evaluation every 60 frames on 6
#: validation worlds.
SMALL = [*fast_overrides(max_steps=30, learning_episodes=12, checkpoint_every=4, attack_point=2),
         "env.batch_size=6", "trainer.eval_every_frames=60", "trainer.eval_worlds=6"]


def _cfg(run_dir: Path, *extra: str, name: str = "td3", settings: str = "fast"):
    return compose_config(f"+experiment={name}", f"+settings={settings}", *SMALL,
                          f"output_dir={run_dir}", *extra)


def _policy(path: Path) -> dict:
    return load_policy(path)[0].state_dict()


def _same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# -- the preset ----------------------------------------------------------------------------
@pytest.mark.parametrize("settings", ["fast", "[fast,disturbed_learning]"])
def test_the_preset_composes_with_the_disturbed_learning_world(settings):
    cfg = resolve_config(compose_config("+experiment=robust_ddpg", f"+settings={settings}"))
    preset = compose_config("+experiment=robust_ddpg", "+settings=fast")
    assert cfg.env.batch_size == preset.env.batch_size > 1
    assert 0 < cfg.trainer.utd_ratio < 1 and cfg.trainer.eval_every_frames > 0
    assert cfg.tricks.delayed_learning and cfg.tricks.adversarial_attack
    disturbed = settings != "fast"
    assert (cfg.env.world.sigma_xdot == 15.0) is disturbed


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_a_short_fast_run_of_every_experiment(tmp_path, name):
    result = train(_cfg(tmp_path / "run", name=name))
    run = result.run_dir
    for artifact in ("eval.csv", "eval_curve.png", "best.pt", "policy.pt", "metrics.csv"):
        assert (run / artifact).is_file(), artifact
    rows = read_eval_csv(run / "eval.csv")
    assert len(rows) >= 2
    assert rows[-1].frames == result.summary["frames"]  # the end of the learning stage
    assert result.summary["completed"] and result.summary["stopped"] is None
    assert result.summary["validation"]["best"] == max(
        (r.__dict__ for r in rows), key=lambda r: (r["disturbed_hit"], r["clean_hit"]))


def test_eval_rows_are_monotone_and_at_the_interval(tmp_path):
    result = train(_cfg(tmp_path / "run", "trainer.learning_episodes=20"))
    with open(result.run_dir / "eval.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == EVAL_FIELDS
        raw = list(reader)
    rows = read_eval_csv(result.run_dir / "eval.csv")
    assert len(raw) == len(rows) >= 3
    frames, walls = [r.frames for r in rows], [r.wall_s for r in rows]
    assert frames == sorted(set(frames)) and walls == sorted(walls) and walls[0] > 0
    # one evaluation at the first batch that reaches each multiple of 60 frames, then the end
    assert [f // 60 for f in frames[:-1]] == list(range(1, len(frames)))
    assert all(f % 6 == 0 for f in frames)  # whole batches of 6 worlds
    assert [r.episodes for r in rows] == sorted(r.episodes for r in rows)
    assert rows[-1].episodes >= 20
    for r in rows:
        for cond in ("clean", "disturbed"):
            rates = [getattr(r, f"{cond}_{k}") for k in ("hit", "crash", "lost")]
            assert sum(rates) == pytest.approx(1.0)
            assert all(round(6 * x) == pytest.approx(6 * x) for x in rates)  # counts of 6 worlds


def test_evaluating_does_not_change_what_the_run_learns(tmp_path):
    with_eval = train(_cfg(tmp_path / "a"))
    without = train(_cfg(tmp_path / "b", "trainer.eval_every_frames=0"))
    assert not (without.run_dir / "eval.csv").exists() and "validation" not in without.summary
    assert ((with_eval.run_dir / "metrics.csv").read_text()
            == (without.run_dir / "metrics.csv").read_text())
    assert _same_weights(_policy(with_eval.run_dir / "policy.pt"),
                         _policy(without.run_dir / "policy.pt"))


class _ScriptedWorlds:
    """Stands in for the validation flights: scripted rates, and the actor's weights at each."""

    def __init__(self, disturbed_hits: list[float]) -> None:
        self.hits, self.weights = list(disturbed_hits), []

    def fly(self, actor) -> dict[str, float]:
        self.weights.append({k: v.clone() for k, v in actor.state_dict().items()})
        d = self.hits.pop(0) if self.hits else 0.0
        return {"clean_hit": 0.9, "clean_crash": 0.1, "clean_lost": 0.0,
                "disturbed_hit": d, "disturbed_crash": 1.0 - d, "disturbed_lost": 0.0}


def _scripted(monkeypatch, hits: list[float]) -> _ScriptedWorlds:
    worlds = _ScriptedWorlds(hits)
    monkeypatch.setattr("uav_torchrl.pipeline.factories.ValidationWorlds", lambda *a, **k: worlds)
    return worlds


def test_best_pt_is_the_policy_of_the_row_with_the_best_disturbed_hit(tmp_path, monkeypatch):
    worlds = _scripted(monkeypatch, [0.2, 0.6, 0.4, 0.6, 0.1])
    result = train(_cfg(tmp_path / "run", "trainer.learning_episodes=20"))
    rows = read_eval_csv(result.run_dir / "eval.csv")
    assert [r.disturbed_hit for r in rows[:5]] == [0.2, 0.6, 0.4, 0.6, 0.1]
    best = _policy(result.run_dir / "best.pt")
    assert _same_weights(best, worlds.weights[1])  # the first of the tied 0.6 rows
    assert not _same_weights(best, worlds.weights[3])
    assert result.summary["validation"]["best"]["frames"] == rows[1].frames


def test_stop_at_hit_ends_the_run_after_that_evaluation(tmp_path, monkeypatch):
    _scripted(monkeypatch, [0.2, 0.5, 0.9])
    result = train(_cfg(tmp_path / "run", "trainer.learning_episodes=200",
                        "trainer.stop_at_hit=0.8"))
    rows = read_eval_csv(result.run_dir / "eval.csv")
    assert [r.disturbed_hit for r in rows] == [0.2, 0.5, 0.9]
    s = result.summary
    assert s["stopped"] == "stop_at_hit" and s["completed"] is False
    assert s["frames"] == rows[-1].frames and s["exploiting"]["episodes"] == 0
    for artifact in ("policy.pt", "best.pt", "checkpoints/last.pt", "eval_curve.png"):
        assert (result.run_dir / artifact).is_file(), artifact
    assert _same_weights(_policy(result.run_dir / "best.pt"), _policy(result.run_dir / "policy.pt"))


def test_max_wall_s_ends_the_run_cleanly_with_a_last_evaluation(tmp_path):
    result = train(_cfg(tmp_path / "run", "trainer.learning_episodes=500",
                        "trainer.eval_every_frames=600000", "trainer.max_wall_s=0.01"))
    s = result.summary
    assert s["stopped"] == "max_wall_s" and s["completed"] is False
    rows = read_eval_csv(result.run_dir / "eval.csv")
    assert len(rows) == 1 and rows[0].frames == s["frames"] > 0
    assert json.loads((result.run_dir / "summary.json").read_text())["stopped"] == "max_wall_s"
    for artifact in ("policy.pt", "best.pt", "checkpoints/last.pt"):
        assert (result.run_dir / artifact).is_file(), artifact


def test_max_frames_ends_the_learning_stage_at_the_frame_budget(tmp_path):
    result = train(_cfg(tmp_path / "run", "trainer.learning_episodes=500",
                        "trainer.exploiting_episodes=3", "trainer.eval_every_frames=600000",
                        "trainer.max_frames=300"))
    s = result.summary
    assert s["completed"] and s["stopped"] is None
    # the learning stage ends at the first collected batch that reaches the budget
    cfg = yaml.safe_load((result.run_dir / "config.yaml").read_text())
    per_batch = cfg["env"]["batch_size"] * cfg["trainer"]["steps_per_batch"]
    rows = read_eval_csv(result.run_dir / "eval.csv")
    assert len(rows) == 1 and 300 <= rows[0].frames < 300 + per_batch
    assert s["learning"]["episodes"] < 500 and s["exploiting"]["episodes"] == 3


def test_a_frame_budget_spent_mid_episode_with_no_exploiting_stage_ends_the_run(tmp_path):
    """One world whose every episode is lost at step 30 (no threats, too slow to reach the
    target): the budget of 45 frames is spent mid-episode, after one episode; with no
    exploiting stage the run ends there, not at the next episode's end."""
    result = train(_cfg(tmp_path / "run", "env.batch_size=1", "trainer.steps_per_batch=1",
                        "env.world.num_threats=0", "env.world.v_max=5", "env.world.initial_speed=5",
                        "env.world.min_speed=1", "env.world.discrete_speed=5",
                        "trainer.learning_episodes=500",
                        "trainer.exploiting_episodes=0", "trainer.eval_every_frames=0",
                        "trainer.max_frames=45"))
    s = result.summary
    assert s["completed"] and s["stopped"] is None
    assert s["learning"]["episodes"] == 1 and s["exploiting"]["episodes"] == 0
    assert s["frames"] < 60


def test_a_randomised_run_exploits_in_the_fixed_world(tmp_path):
    from uav_torchrl.pipeline import run as run_module

    cfg = resolve_config(_cfg(tmp_path / "run", settings="[fast,randomised_worlds]"))
    p = make_pipeline(cfg)
    try:
        batches = iter(p.collector)
        learning = next(batches)["state", "threat_radii"]
        run_module._switch_to_exploiting(p, cfg, live=True)
        # the first batch after the switch: every world, also those in flight, is a fixed one
        exploiting = next(batches)["state"][:, 0]
    finally:
        p.collector.shutdown()
    fixed = cfg.env.world.num_threats

    def distinct(radii_row, centres_row):
        return len({(float(r), *map(float, c)) for r, c in zip(radii_row, centres_row)})

    assert learning.shape[-1] > fixed
    assert {distinct(exploiting["threat_radii"][i], exploiting["threat_centres"][i])
            for i in range(exploiting.batch_size[0])} == {fixed}
    assert bool((exploiting["steps"] == 0).all())  # fresh episodes, none carried over


def test_a_randomised_run_cut_while_exploiting_resumes_to_the_same_run(tmp_path):
    extra = ("trainer.learning_episodes=12", "trainer.exploiting_episodes=36")
    full = train(_cfg(tmp_path / "full", *extra, settings="[fast,randomised_worlds]"))
    cut = train(_cfg(tmp_path / "cut", *extra, settings="[fast,randomised_worlds]"),
                stop_after_episodes=18)
    assert cut.summary["completed"] is False
    resumed = resume(cut.run_dir)
    assert (resumed.run_dir / "metrics.csv").read_text() == (full.run_dir / "metrics.csv").read_text()


@pytest.mark.parametrize("extra", [(), ("algo.n_steps=3", "algo.buffer_size=100")],
                         ids=["td0", "n_step_wrapping_replay"])
def test_a_cut_fast_run_resumes_to_the_same_run(tmp_path, extra):
    full = train(_cfg(tmp_path / "full", "trainer.learning_episodes=20", *extra))
    cut = train(_cfg(tmp_path / "cut", "trainer.learning_episodes=20", *extra), stop_after_episodes=9)
    assert cut.summary["completed"] is False
    resumed = resume(cut.run_dir)
    assert (resumed.run_dir / "metrics.csv").read_text() == (full.run_dir / "metrics.csv").read_text()

    def measured(run_dir):  # every column but the wall-clock
        return [{k: v for k, v in r.__dict__.items() if k != "wall_s"}
                for r in read_eval_csv(run_dir / "eval.csv")]

    assert measured(resumed.run_dir) == measured(full.run_dir)
    for f in ("policy.pt", "best.pt"):
        assert _same_weights(_policy(full.run_dir / f), _policy(resumed.run_dir / f)), f


# -- the update-to-data ratio ----------------------------------------------------------------
def test_the_ratio_gives_floor_of_steps_times_ratio_updates_at_every_call():
    calls = []
    learner = DelayedLearning(lambda n: calls.append(n) or {}, mode="episode", update_ratio=0.3)
    from tensordict import TensorDict

    def batch(lengths: list[int]):  # one finished episode per entry, [B=len, T=1]
        b = len(lengths)
        return TensorDict({("next", "done"): torch.ones(b, 1, 1, dtype=torch.bool),
                           ("next", "step_count"): torch.tensor(lengths).view(b, 1, 1)}, [b, 1])

    total = 0
    for lengths in ([7], [3, 5], [1], [10, 10, 1], [2]):
        learner.on_batch(batch(lengths))
        total += sum(lengths)
        assert learner.updates_done == sum(calls) == (total * 3) // 10  # exactly floor(0.3 n)
    state = learner.state_dict()
    again = DelayedLearning(lambda n: {}, mode="episode", update_ratio=0.3)
    again.load_state_dict(state)
    assert again.scheduled_steps == total == 39


def test_the_ratio_in_step_mode_counts_frames():
    from tensordict import TensorDict

    learner = DelayedLearning(lambda n: {}, mode="step", update_ratio=0.125)
    td = TensorDict({("next", "done"): torch.zeros(4, 5, 1, dtype=torch.bool)}, [4, 5])
    for k in range(1, 7):
        learner.on_batch(td)
        assert learner.updates_done == (20 * k) // 8


def test_an_old_checkpoint_without_the_step_count_resumes_at_ratio_one():
    learner = DelayedLearning(lambda n: {}, mode="episode")
    state = learner.state_dict()
    state.pop("scheduled_steps")
    state.update(updates_done=40, pending_updates=3, dropped_updates=5)
    learner.load_state_dict(state)
    assert learner.scheduled_steps == 48


def test_the_run_makes_the_ratio_of_its_learning_steps(tmp_path):
    result = train(compose_config(
        "+experiment=td3", *fast_overrides(max_steps=30, learning_episodes=6,
                                           exploiting_episodes=0),
        "algo.learning_starts=1", "trainer.utd_ratio=0.5", f"output_dir={tmp_path / 'run'}"))
    frames = sum(r.length for r in result.records if r.stage == "learning")
    assert result.summary["frames"] == frames
    assert result.summary["updates"] == frames // 2


@pytest.mark.parametrize("ratio", [0, -1, float("nan"), float("inf"), True])
def test_a_bad_ratio_is_refused(ratio):
    with pytest.raises(ValueError, match="update_ratio"):
        DelayedLearning(lambda n: {}, update_ratio=ratio)


# -- the attack at B > 1 ---------------------------------------------------------------------
def test_the_attack_perturbs_every_world_of_a_batch():
    cfg = resolve_config(compose_config("+experiment=robust_ddpg", "+settings=fast",
                                        *fast_overrides(max_steps=30, attack_point=1),
                                        "env.batch_size=16"))
    p = make_pipeline(cfg)
    try:
        batch = p.env.rollout(4, p.agent.policy, break_when_any_done=False)
    finally:
        p.collector.shutdown()
    clean, seen = batch["observation_clean"], batch["observation"]
    assert clean.shape[:2] == (16, 4)
    # Algorithm 2 keeps the clean observation where no candidate lowers Q', so a step may go
    # unperturbed; every world is attacked at some step, and most steps are
    perturbed = (clean != seen).any(-1)
    assert bool(perturbed.any(-1).all()), "a world flew unattacked"
    assert perturbed.float().mean() > 0.75


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("override, key", [
    ("trainer.utd_ratio=0", "trainer.utd_ratio=0"),
    ("trainer.utd_ratio=-0.5", "trainer.utd_ratio=-0.5"),
    ("env.batch_size=0", "env.batch_size=0"),
    ("trainer.eval_every_frames=5", "trainer.eval_every_frames=5"),
    ("trainer.eval_worlds=0", "trainer.eval_worlds=0"),
    ("trainer.max_wall_s=0", "trainer.max_wall_s=0"),
    ("trainer.max_frames=0", "trainer.max_frames=0"),
    ("trainer.stop_at_hit=1.5", "trainer.stop_at_hit=1.5"),
])
def test_bad_fast_settings_are_one_line_errors_before_anything_runs(tmp_path, override, key):
    run_dir = tmp_path / "run"
    with pytest.raises(ConfigError) as err:
        train(_cfg(run_dir, override))
    message = str(err.value)
    assert message.startswith(key) and "\n" not in message
    assert not run_dir.exists()


def test_stop_at_hit_without_evaluations_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"^trainer.stop_at_hit=0.5 needs evaluations"):
        train(_cfg(tmp_path / "run", "trainer.eval_every_frames=0", "trainer.stop_at_hit=0.5"))


# -- the evaluation pieces -------------------------------------------------------------------
def test_validation_worlds_are_their_own_seeds_and_repeat():
    from uav_torchrl.envs import UAVWorldConfig
    from uav_torchrl.envs.deploy import deploy_from_seeds

    world = UAVWorldConfig(num_threats=4, max_steps=30)
    v = ValidationWorlds(world, num_worlds=5, seed=200_000, noise_seed=3)
    ref = deploy_from_seeds(range(200_000, 200_005), world)
    assert torch.equal(v.scenarios["position"], ref["position"])

    def straight(td):
        return td.set("action", torch.zeros(*td.batch_size, 2))

    assert v.fly(straight) == v.fly(straight)
    with pytest.raises(ValueError, match=r"trainer.eval_worlds=0"):
        ValidationWorlds(world, num_worlds=0, seed=0, noise_seed=0)


def test_levels_and_best_row():
    def row(frames, clean, disturbed):
        return EvalRow(frames, 0, 0, float(frames), clean, 1 - clean, 0.0, disturbed,
                       1 - disturbed, 0.0)

    rows = [row(1, 0.93, 0.9), row(2, 0.95, 0.8), row(3, 0.96, 0.89), row(4, 0.99, 0.89)]
    assert first_reaching(rows, "clean94").frames == 2
    assert first_reaching(rows, "robust88").frames == 3
    assert first_reaching(rows[:2], "robust88") is None
    log = EvalLog()
    assert [log.add(r) for r in rows] == [True, False, False, False]
    assert log.best.frames == 1
    tie = EvalLog()
    assert [tie.add(r) for r in rows[2:]] == [True, True]  # same disturbed hit: the higher clean
    assert [tie.add(r) for r in (row(5, 0.99, 0.89),)] == [False]  # a full tie keeps the earlier
    assert tie.best.frames == 4


def test_the_exploiting_stage_flies_its_full_count_after_extra_learning_episodes(tmp_path):
    """With 16 worlds the batch that ends the learning stage finishes more than its 12 learning
    episodes (16 here); the exploiting stage still has its 5, in one run and across a resume."""
    def stages(result):
        learnt = sum(r.stage == "learning" for r in result.records)
        return learnt, sum(r.stage == "exploiting" for r in result.records)

    extra = ("trainer.exploiting_episodes=5", "env.batch_size=16")
    full = train(_cfg(tmp_path / "full", *extra))
    learnt, exploited = stages(full)
    assert learnt > 12 and exploited == 5 and full.summary["completed"]
    cut = train(_cfg(tmp_path / "cut", *extra),
                stop_after_episodes=learnt + 1)  # a checkpoint in the exploiting stage
    resumed = resume(cut.run_dir)
    assert stages(resumed) == (learnt, 5) and resumed.summary["completed"]
    assert (resumed.run_dir / "metrics.csv").read_text() == (full.run_dir / "metrics.csv").read_text()


# -- LayerNorm in the critic or the actor ---------------------------------------------------
def _norms(module: nn.Module) -> list[nn.LayerNorm]:
    return [m for m in module.modules() if isinstance(m, nn.LayerNorm)]


@pytest.mark.parametrize("normed,name", [("critic", "ddpg"), ("critic", "td3"), ("critic", "sac"),
                                         ("actor", "td3"), ("actor", "sac")])
def test_layer_norm_switch_normalises_its_own_network_and_the_files_rebuild_it(tmp_path, normed, name):
    """``network.critic_layer_norm`` / ``network.actor_layer_norm``: every hidden layer of that
    network is LayerNorm-ed, its scales are learnt, the exported file rebuilds with them, the
    other network has none, and both compute finite outputs."""
    other = "actor" if normed == "critic" else "critic"
    result = train(_cfg(tmp_path / "run", f"network.{normed}_layer_norm=true", name=name))
    critic, info = load_critic(result.run_dir / "critic.pt")
    actor, world = load_policy(result.run_dir / "policy.pt")
    nets = {"critic": critic, "actor": actor}
    norms = _norms(nets[normed])
    assert [m.normalized_shape for m in norms] == [(100,), (100,)]
    # the files' weights (the critic's: target member 0 for twin critics) hold LayerNorm
    # scales learnt away from their initial ones
    assert all(not torch.allclose(m.weight, torch.ones_like(m.weight)) for m in norms)
    assert not _norms(nets[other])
    assert getattr(info.network, f"{normed}_layer_norm") and not getattr(info.network, f"{other}_layer_norm")
    obs = torch.randn(64, world.observation_size)
    q = critic(TensorDict({"observation": obs, "action": torch.rand(64, 2) * 2 - 1}, [64]))["state_action_value"]
    action = actor(TensorDict({"observation": obs}, [64]))["action"]
    assert q.shape == (64, 1) and action.shape == (64, 2)
    assert torch.isfinite(q).all() and torch.isfinite(action).all()
