"""DAgger from the planner (`uav_torchrl.imitation`), whose teacher knows the world or only what
the sensor has seen."""

from __future__ import annotations

import csv
import importlib
import json

import pytest
import torch
from tensordict import TensorDict

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.imitation import DaggerConfig, dagger
from uav_torchrl.imitation.__main__ import main
from uav_torchrl.imitation.dagger import collect, fit
from uav_torchrl.pipeline.export import load_policy
from uav_torchrl.pipeline.flights import fly_policy
from uav_torchrl.pipeline.models import deterministic_actor
from uav_torchrl.pipeline.schema import NetworkConf
from uav_torchrl.planners import MPPIPlanner

WORLD = UAVWorldConfig(observation_encoding="relative", num_threats=8, max_steps=60,
                       compile_step=False, check_actions=False)
PLANNER = dict(samples=8, horizon=10, compile=False, cost_to_go="euclidean")


def _spinner(td):
    """A student that circles: full speed, hard left."""
    return td.set("action", torch.tensor([1.0, -1.0]).expand(td.batch_size[0], 2).clone())


def test_beta_one_flies_the_teacher_and_beta_zero_the_student():
    env = UAVWorldEnv(WORLD, batch_size=12, seed=4)
    teacher = MPPIPlanner(WORLD, PLANNER)
    gen = torch.Generator().manual_seed(0)
    alone = collect(env, teacher, None, 1.0, gen, WORLD.max_steps)
    env.set_seed(4)
    mixed = collect(env, teacher, _spinner, 1.0, gen, WORLD.max_steps)
    assert alone[2] == mixed[2] and torch.equal(alone[1], mixed[1])  # the teacher flew both
    env.set_seed(4)
    student = collect(env, teacher, _spinner, 0.0, gen, WORLD.max_steps)
    flown = fly_policy(_spinner, WORLD, num_worlds=12, seed=4)
    assert student[2]["hit"] == int((flown.outcome == 1).sum())
    assert student[2]["crash"] == int((flown.outcome == 2).sum())
    # one label per step of each running world: as many as the student's steps
    assert student[0].shape[0] == student[1].shape[0] == int(flown.length.sum())
    assert alone[2]["hit"] > student[2]["hit"]
    # the labels are the teacher's, not the action flown
    assert not bool((student[1] == torch.tensor([1.0, -1.0])).all(-1).all())


def test_the_refit_learns_the_labels():
    env = UAVWorldEnv(WORLD, batch_size=8, seed=1)
    obs, labels, _ = collect(env, MPPIPlanner(WORLD, PLANNER), None, 1.0,
                             torch.Generator().manual_seed(0), WORLD.max_steps)
    student = deterministic_actor(WORLD.observation_size, env.action_spec_unbatched,
                                  NetworkConf(hidden=[64, 64]))

    def mse():
        with torch.no_grad():
            pred = student(TensorDict({"observation": obs}, batch_size=[obs.shape[0]]))["action"]
        return float(((pred - labels) ** 2).mean())

    before = mse()
    fit(student, obs, labels, DaggerConfig(fit_steps=400, batch_size=256, lr=3e-3),
        torch.Generator().manual_seed(0))
    assert mse() < 0.5 * before


def test_a_short_dagger_run_writes_its_rows_and_a_policy_every_tool_flies(tmp_path):
    cfg = DaggerConfig(rounds=1, worlds=6, max_steps=30, fit_steps=20, batch_size=64,
                       hidden=(16,), val_worlds=3)
    rows = dagger(tmp_path, WORLD, PLANNER, cfg, progress=lambda _: None)
    with (tmp_path / "dagger.csv").open() as fh:
        read = list(csv.DictReader(fh))
    assert [int(r["round"]) for r in read] == [0, 1] and [r["beta"] for r in rows] == [1.0, 0.5]
    assert int(read[1]["labels"]) > int(read[0]["labels"]) > 0
    assert {"clean_hit", "disturbed_hit", "density_0.5_hit"} <= set(read[0])
    actor, world = load_policy(tmp_path / "policy.pt")
    assert world.observation_encoding == "relative" and not world.randomised
    assert (tmp_path / "round0.pt").is_file() and (tmp_path / "round1.pt").is_file()
    fly_policy(actor, world, num_worlds=2, seed=0)


@pytest.mark.parametrize("field, value", [("rounds", -1), ("worlds", 0), ("beta", 1.5),
                                          ("lr", 0.0), ("fit_steps", 0)])
def test_bad_settings_are_one_line_errors_naming_the_key(field, value):
    with pytest.raises(ValueError, match=rf"^dagger.{field}={value!r}: expected"):
        DaggerConfig(**{field: value})


def test_the_command_line_names_a_bad_world_key(tmp_path):
    with pytest.raises(SystemExit, match="max_stepz"):
        main(["--out", str(tmp_path), "--world", "max_stepz=3"])
    with pytest.raises(SystemExit, match="expected KEY=VALUE"):
        main(["--out", str(tmp_path), "--world", "oops"])


def test_the_teacher_can_know_only_what_the_sensor_has_seen(tmp_path, monkeypatch):
    """``--knowledge sensor``: the labels come from the planner told what the sensor sees."""
    module = importlib.import_module("uav_torchrl.imitation.dagger")
    built = []
    real = module.make_planner
    monkeypatch.setattr(module, "make_planner", lambda *a, **k: built.append(a[2]) or real(*a, **k))
    main(["--out", str(tmp_path), "--knowledge", "sensor", "--rounds", "0", "--worlds", "2",
          "--max-steps", "5", "--fit-steps", "2", "--batch-size", "8", "--hidden", "8",
          "--val-worlds", "1", "--world", "num_threats=4", "max_steps=10",
          "--planner", "samples=4", "horizon=3", "compile=false"])
    assert built == ["sensor"]
    assert json.loads((tmp_path / "dagger.json").read_text())["knowledge"] == "sensor"
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--knowledge", "everything"])
