"""Recipe ablation across conditions (`uav_torchrl.analysis.recipe`)."""

from __future__ import annotations

import json

import pytest
import torch
import yaml

from uav_torchrl.analysis import recipe
from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.pipeline.export import export_policy
from uav_torchrl.pipeline.models import deterministic_actor
from uav_torchrl.pipeline.schema import NetworkConf

WORLD = UAVWorldConfig(observation_encoding="relative", max_steps=40)


def _run(path, seed: int) -> None:
    path.mkdir(parents=True)
    torch.manual_seed(seed)
    net = NetworkConf(hidden=[8])
    env = UAVWorldEnv(WORLD, batch_size=1, seed=0)
    actor = deterministic_actor(WORLD.observation_size, env.action_spec_unbatched, net, "cpu")
    export_policy(path / "policy.pt", actor, algorithm="td3", network=net, world=WORLD)
    (path / "eval.csv").write_text(
        "frames,updates,episodes,wall_s,clean_hit,clean_crash,clean_lost,disturbed_hit,"
        "disturbed_crash,disturbed_lost\n100,1,2,1.0,0.5,0.5,0,0.25,0.75,0\n")


def _study(tmp_path, seeds=(0, 1)):
    study = tmp_path / "study.yaml"
    study.write_text(yaml.safe_dump({
        "runs_root": str(tmp_path / "runs"), "worlds": 6, "world_seed": 300_000,
        "rows": [{"name": "a", "setting": "A", "command": "python -m uav_torchrl.train X",
                  "seeds": list(seeds)}]}))
    return study


@pytest.fixture(autouse=True)
def _small_conditions(monkeypatch):
    # the densest condition at 0.2: the same code path, a fraction of the threats
    monkeypatch.setitem(recipe.CONDITIONS, "density_0.5", ((0.0, 0.0, 0.0), {"threat_density": 0.2}))


def test_every_condition_is_flown_on_the_same_worlds_and_tabulated(tmp_path, monkeypatch):
    for s in (0, 1):
        _run(tmp_path / "runs" / f"a_s{s}", s)
    seen = []
    real = recipe.fly_policy

    def spy(actor, world, **kw):
        seen.append((world.threat_density, kw["num_worlds"], kw["seed"], kw["disturbance"]))
        res = real(actor, world, **kw)
        res.outcome[:] = 1 if world.threat_density is None else 2  # hit / crash, known rates
        return res

    monkeypatch.setattr(recipe, "fly_policy", spy)
    md = recipe.main([str(_study(tmp_path)), "--out", str(tmp_path / "out")])
    # two policies x three conditions, all on the same 6 worlds of seed 300000
    assert len(seen) == 6 and {(n, s) for _, n, s, _ in seen} == {(6, 300_000)}
    assert sorted({d for d, *_ in seen}, key=str) == [0.2, None]
    line = next(x for x in md.splitlines() if x.startswith("| a |"))
    assert "| 2 | 100.0 ± 0.0 (100.0, 100.0) | 100.0 ± 0.0 (100.0, 100.0) | 0.0 ± 0.0 (0.0, 0.0) |" in line
    assert "`python -m uav_torchrl.train X`" in md
    for f in ("recipe.md", "recipe.png", "recipe_curves.png"):
        assert (tmp_path / "out" / f).stat().st_size > 0


def test_the_cache_is_used_until_the_policy_changes(tmp_path, monkeypatch):
    _run(tmp_path / "runs" / "a_s0", 0)
    study = _study(tmp_path, seeds=(0,))
    recipe.main([str(study), "--out", str(tmp_path / "out")])
    cached = json.loads((tmp_path / "runs" / "a_s0" / "conditions.json").read_text())
    assert set(cached["rates"]) == set(recipe.CONDITIONS)

    def refuse(*a, **k):
        raise AssertionError("flown again")

    monkeypatch.setattr(recipe, "fly_policy", refuse)
    recipe.main([str(study), "--out", str(tmp_path / "out")])  # cached: not flown
    (tmp_path / "runs" / "a_s0" / "policy.pt").unlink()
    _run_policy_only = tmp_path / "other"
    _run(_run_policy_only, 5)
    (tmp_path / "runs" / "a_s0" / "policy.pt").write_bytes((_run_policy_only / "policy.pt").read_bytes())
    with pytest.raises(AssertionError, match="flown again"):
        recipe.main([str(study), "--out", str(tmp_path / "out")])


def test_a_study_without_rows_is_refused_in_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("runs_root: x\n")
    with pytest.raises(SystemExit, match=r"bad.yaml: a study file needs 'runs_root' and a list"):
        recipe.main([str(bad), "--out", str(tmp_path / "out")])
