"""A planner teacher in the collector (``exploration.teacher_*``, ``TeacherMix``) and the
Q-filtered behaviour cloning of its transitions."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from _configs import compose_config, fast_overrides, resume
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import TD3Loss

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.modules import TEACHER_KEY, TeacherMix
from uav_torchrl.modules.teacher_mix import teacher_worlds
from uav_torchrl.pipeline import train
from uav_torchrl.pipeline.episodes import EpisodeLog, EpisodeRecord
from uav_torchrl.pipeline.outputs import stage_rates
from uav_torchrl.pipeline.validation import ConfigError
from uav_torchrl.planners import MPPIPlanner, SensedPlanner
from uav_torchrl.trainers.objectives import make_objective

WORLD = UAVWorldConfig(num_threats=4, max_steps=40, compile_step=False)
SMALL_PLANNER = {"samples": 8, "horizon": 6, "compile": False}


class _Constant:
    """A teacher that commands ``value`` in every world it is asked about."""

    def __init__(self, value: float) -> None:
        self.value, self.asked = value, []

    def act(self, state):
        self.asked.append(state["position"].shape[0])
        return torch.full((state["position"].shape[0], 2), self.value)


def _zeros_policy():
    return TensorDictModule(lambda obs: torch.zeros(*obs.shape[:-1], 2), in_keys=["observation"],
                            out_keys=["action"])


def _reset(n: int = 5, seed: int = 0):
    env = UAVWorldEnv(WORLD, batch_size=n, seed=seed)
    return env, env.reset()


# -- TeacherMix ----------------------------------------------------------------------------
def _mix_once(exploration: ExplorationType):
    """A constant teacher (0.5) on worlds [0, 2) of 5 beside a policy of zeros, one step."""
    teacher = _Constant(0.5)
    _, td = _reset()
    with set_exploration_type(exploration):
        return TeacherMix(_zeros_policy(), teacher, 2)(td), teacher


def test_the_teacher_flies_the_first_k_worlds_while_exploring():
    out, teacher = _mix_once(ExplorationType.RANDOM)
    assert torch.equal(out["action"][:2], torch.full((2, 2), 0.5))
    assert torch.equal(out["action"][2:], torch.zeros(3, 2))
    assert out[TEACHER_KEY].tolist() == [True, True, False, False, False]
    assert teacher.asked == [2]  # only the teacher's worlds are planned


def test_deterministic_flights_are_the_policys_alone():
    out, teacher = _mix_once(ExplorationType.DETERMINISTIC)
    assert torch.equal(out["action"], torch.zeros(5, 2))
    assert not out[TEACHER_KEY].any() and teacher.asked == []


@pytest.mark.parametrize("share,worlds,k", [(0.0, 8, 0), (0.25, 256, 64), (0.3, 4, 1)])
def test_teacher_worlds_round_the_share(share, worlds, k):
    assert teacher_worlds(share, worlds) == k


@pytest.mark.parametrize("share", [-0.1, 1.0, True])
def test_a_share_outside_zero_one_is_refused(share):
    with pytest.raises(ValueError, match=r"exploration.teacher_share="):
        teacher_worlds(share, 8)


def test_a_share_that_leaves_the_learner_no_world_is_refused():
    with pytest.raises(ValueError, match=r"teacher_share=0.9: the teacher would fly all 2 worlds"):
        teacher_worlds(0.9, 2)


@pytest.mark.parametrize("knowledge", ["world", "memory"])
def test_the_teachers_plans_travel_with_the_module_state(knowledge):
    def mix_of():
        planner = (MPPIPlanner(WORLD, SMALL_PLANNER) if knowledge == "world"
                   else SensedPlanner(WORLD, SMALL_PLANNER, knowledge))
        return TeacherMix(_zeros_policy(), planner, 3)

    env, td = _reset(n=4, seed=3)
    first = mix_of()
    with set_exploration_type(ExplorationType.RANDOM):
        for _ in range(4):
            td = env.step(first(td))
            td = td["next"].clone()
        saved = first.state_dict()
        second = mix_of()
        second.load_state_dict(saved)
        a, b = first(td.clone())["action"], second(td.clone())["action"]
    assert torch.equal(a, b)
    fresh = mix_of()  # a planner without the saved plans decides otherwise
    with set_exploration_type(ExplorationType.RANDOM):
        assert not torch.equal(fresh(td.clone())["action"], a)


# -- the Q-filtered behaviour cloning ----------------------------------------------------------
def _td3(obs_dim: int = 3):
    from uav_torchrl.pipeline.models import deterministic_actor, q_critic
    from uav_torchrl.pipeline.schema import NetworkConf

    env = UAVWorldEnv(WORLD, batch_size=1)
    spec = env.action_spec_unbatched
    net = NetworkConf(hidden=[8])
    torch.manual_seed(0)
    actor = deterministic_actor(obs_dim, spec, net, "cpu")
    critic = q_critic(obs_dim, spec, net, "cpu")
    return TD3Loss(actor, critic, action_spec=spec), actor


def _batch(n: int, teacher: torch.Tensor, action: torch.Tensor, obs_dim: int = 3) -> TensorDict:
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(n, obs_dim, generator=g)
    return TensorDict({
        "observation": obs, "action": action, TEACHER_KEY: teacher,
        "next": {"observation": torch.randn(n, obs_dim, generator=g),
                 "reward": torch.randn(n, 1, generator=g),
                 "done": torch.zeros(n, 1, dtype=torch.bool),
                 "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


def _actor_loss(objective, batch) -> torch.Tensor:
    torch.manual_seed(5)  # the target smoothing noise
    total, metrics = objective(batch, True)
    return total - metrics["loss_qvalue"]


def test_the_cloning_term_is_the_mean_over_teacher_rows_the_critic_prefers():
    loss, actor = _td3()
    n = 64
    action = torch.rand(n, 2) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0])
    teacher = torch.arange(n) % 2 == 0
    batch = _batch(n, teacher, action)
    plain = _actor_loss(make_objective(loss), batch)
    cloned = _actor_loss(make_objective(loss, bc_weight=3.0), batch)
    # the oracle: TorchRL's own modules, not the objective's tensor networks
    with torch.no_grad():
        mine = actor(batch.select("observation").clone())["action"]
        params = loss.qvalue_network_params[0]
        with params.to_module(loss.qvalue_network):
            q_teacher = loss.qvalue_network(batch.select("observation", "action").clone())
            q_mine = loss.qvalue_network(TensorDict({"observation": batch["observation"],
                                                     "action": mine}, [n]))
    keep = teacher & (q_teacher["state_action_value"] > q_mine["state_action_value"]).squeeze(-1)
    assert 0 < int(keep.sum()) < int(teacher.sum())  # the filter drops some teacher rows
    expected = ((mine - action).pow(2).sum(-1)[keep]).mean()
    torch.testing.assert_close(cloned - plain, 3.0 * expected, rtol=1e-5, atol=1e-6)


def test_rows_no_teacher_flew_are_not_cloned():
    loss, _ = _td3()
    n = 32
    batch = _batch(n, torch.zeros(n, dtype=torch.bool), torch.rand(n, 2))
    torch.testing.assert_close(_actor_loss(make_objective(loss, bc_weight=3.0), batch),
                               _actor_loss(make_objective(loss), batch))


def test_the_objective_reads_the_teacher_flag_only_when_cloning():
    loss, _ = _td3()
    keys = ["observation", "action", ("next", "observation"), ("next", "reward"),
            ("next", "terminated"), TEACHER_KEY]
    assert TEACHER_KEY not in make_objective(loss).select_keys(keys)
    assert TEACHER_KEY in make_objective(loss, bc_weight=1.0).select_keys(keys)


@pytest.mark.parametrize("weight", [-1.0, float("nan")])
def test_a_bad_cloning_weight_is_refused(weight):
    loss, _ = _td3()
    with pytest.raises(ValueError, match=r"bc_weight="):
        make_objective(loss, bc_weight=weight)


# -- the episodes a teacher flew ---------------------------------------------------------------
def _record(i: int, world: int, outcome: str, stage: str = "learning") -> EpisodeRecord:
    return EpisodeRecord(episode=i, stage=stage, outcome=outcome, ret=0.0, length=1,
                         path_length=0.0, flight_time=0.0, epsilon=0.0, world=world)


def test_the_rates_leave_the_teachers_episodes_out():
    records = [_record(1, 0, "hit"), _record(2, 1, "hit"), _record(3, 2, "crash"),
               _record(4, 3, "crash"), _record(5, 0, "hit", stage="exploiting")]
    log = EpisodeLog(window=10, teacher_worlds=2)
    log.load_state_dict({"records": [r.__dict__ for r in records], "window": 10})
    assert log.rates()["hit"] == pytest.approx(1 / 3)  # worlds 2, 3 learning; world 0 exploiting
    assert stage_rates(records, "learning", 10, teacher_worlds=2)["crash"] == 1.0
    assert stage_rates(records, "exploiting", 10, teacher_worlds=2)["hit"] == 1.0


# -- the pipeline --------------------------------------------------------------------------------
SMALL = [*fast_overrides(max_steps=30, learning_episodes=16, checkpoint_every=4),
         "env.batch_size=4", "trainer.eval_every_frames=0", "exploration.teacher_samples=8",
         "exploration.teacher_horizon=6", "exploration.teacher_share=0.5"]


def _cfg(run_dir: Path, *extra: str):
    return compose_config("+experiment=td3", "+settings=fast", *SMALL, f"output_dir={run_dir}",
                          *extra)


def test_a_run_with_a_teacher_stores_its_rows_and_learns_from_them(tmp_path):
    from uav_torchrl.pipeline.config import resolve_config
    from uav_torchrl.pipeline.factories import make_pipeline

    cfg = resolve_config(_cfg(tmp_path / "p", "exploration.teacher_bc_weight=2"))
    p = make_pipeline(cfg)
    assert isinstance(p.collector.policy, TeacherMix)
    batch = next(iter(p.collector))
    assert batch[TEACHER_KEY][:2].all() and not batch[TEACHER_KEY][2:].any()
    p.learner.on_batch(batch)
    assert TEACHER_KEY in p.buffer.keys


def test_a_cut_run_with_a_teacher_resumes_to_the_same_run(tmp_path):
    # one teacher world of four, so the teacher's episodes and the learner's differ in number
    extra = ("exploration.teacher_share=0.25", "exploration.teacher_bc_weight=2",
             "trainer.rate_window=1000")
    full = train(_cfg(tmp_path / "full", *extra))
    cut = train(_cfg(tmp_path / "cut", *extra), stop_after_episodes=7)
    assert cut.summary["completed"] is False
    resumed = resume(cut.run_dir)
    assert (resumed.run_dir / "metrics.csv").read_text() == (full.run_dir / "metrics.csv").read_text()
    learning = [r for r in _rows(full.run_dir) if r["stage"] == "learning"]
    teachers = [r for r in learning if r["world"] == "0"]
    assert 0 < len(teachers) < len(learning) - len(teachers)
    assert full.summary["learning"]["episodes"] == len(learning) - len(teachers)
    assert full.summary["teacher"]["episodes"] == len(teachers)
    assert full.summary["teacher"]["hit"] == sum(r["outcome"] == "hit" for r in teachers) / len(teachers)


def _rows(run_dir: Path) -> list[dict]:
    import csv

    with open(run_dir / "metrics.csv") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("overrides,key", [
    (("+experiment=dqn", "exploration.teacher_share=0.5"), "exploration.teacher_share=0.5"),
    (("+experiment=td3", "exploration.teacher_bc_weight=1"), "exploration.teacher_bc_weight=1.0"),
    (("+experiment=sac", "exploration.teacher_share=0.5", "exploration.teacher_bc_weight=1"),
     "exploration.teacher_bc_weight=1.0"),
    (("+experiment=td3", "exploration.teacher_knowledge=radar"), "exploration.teacher_knowledge='radar'"),
    (("+experiment=td3", "exploration.teacher_samples=0"), "exploration.teacher_samples=0"),
])
def test_bad_teacher_settings_are_one_line_errors_naming_the_key(tmp_path, overrides, key):
    cfg = compose_config(*overrides, f"output_dir={tmp_path}")
    with pytest.raises(ConfigError) as err:
        train(cfg)
    assert str(err.value).startswith(key) and "\n" not in str(err.value)
    assert not any(tmp_path.iterdir())  # nothing written
