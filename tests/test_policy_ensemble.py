"""Several policies flown as one (`uav_torchrl.modules.PolicyEnsemble`,
`python -m uav_torchrl.pipeline.ensemble`)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uav_torchrl.envs import UAVWorldConfig, UAVWorldEnv
from uav_torchrl.modules import PolicyEnsemble
from uav_torchrl.pipeline.ensemble import export_ensemble, main
from uav_torchrl.pipeline.export import export_policy, load_policy, read_policy_file
from uav_torchrl.pipeline.flights import fly_policy
from uav_torchrl.pipeline.models import deterministic_actor, q_network, stochastic_actor
from uav_torchrl.pipeline.schema import NetworkConf

WORLD = UAVWorldConfig(observation_encoding="relative", max_steps=60)
NET = NetworkConf(hidden=[16])
BUILDERS = {"td3": deterministic_actor, "sac": stochastic_actor, "dqn": q_network}


def _member(path, seed: int, algorithm: str = "td3", world: UAVWorldConfig = WORLD,
            network: NetworkConf = NET):
    torch.manual_seed(seed)
    if algorithm == "dqn":
        world = UAVWorldConfig(observation_encoding="relative", max_steps=60, discrete_actions=True)
    spec = UAVWorldEnv(world, batch_size=1, seed=0).action_spec_unbatched
    actor = BUILDERS[algorithm](world.observation_size, spec, network, "cpu")
    return export_policy(path, actor, algorithm=algorithm, network=network, world=world)


@pytest.fixture
def members(tmp_path):
    return [_member(tmp_path / f"m{k}.pt", seed=k) for k in range(3)]


def _observations(n: int = 64) -> TensorDict:
    return TensorDict({"observation": torch.randn(n, WORLD.observation_size) * 3}, [n])


def _each_member(paths, td) -> np.ndarray:
    """``[K, B, A]``: every member file loaded and called on its own (no vmap, no stacking)."""
    out = []
    for path in paths:
        actor, _ = load_policy(path)
        out.append(actor(td.clone())["action"].detach().numpy())
    return np.stack(out)


@pytest.mark.parametrize("combine, reduce", [("median", np.median), ("mean", np.mean)])
def test_the_action_is_the_members_median_or_mean(members, combine, reduce):
    ens = PolicyEnsemble([load_policy(p)[0] for p in members], combine)
    td = _observations()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        got = ens(td.clone())["action"].numpy()
    want = reduce(_each_member(members, td), axis=0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    assert ens.members == 3


def test_an_even_count_takes_the_mean_of_the_two_middle_actions(tmp_path):
    paths = [_member(tmp_path / f"m{k}.pt", seed=10 + k) for k in range(4)]
    ens = PolicyEnsemble([load_policy(p)[0] for p in paths])
    td = _observations()
    with torch.no_grad():
        got = ens(td.clone())["action"].numpy()
    np.testing.assert_allclose(got, np.median(_each_member(paths, td), axis=0), atol=1e-6)


def test_the_file_loads_as_the_ensemble_and_records_its_members(members, tmp_path):
    out = export_ensemble(tmp_path / "ens.pt", members)
    actor, world = load_policy(out)
    assert isinstance(actor, PolicyEnsemble) and actor.members == 3 and actor.combine == "median"
    assert world == load_policy(members[0])[1]
    td = _observations()
    with torch.no_grad():
        np.testing.assert_allclose(actor(td.clone())["action"].numpy(),
                                   np.median(_each_member(members, td), axis=0), atol=1e-6)
    sources = read_policy_file(out)["ensemble"]["sources"]
    assert [s["sha256"] for s in sources] == [hashlib.sha256(p.read_bytes()).hexdigest() for p in members]


def test_stochastic_members_vote_with_their_modes_and_sample_under_random(tmp_path):
    paths = [_member(tmp_path / f"s{k}.pt", seed=k, algorithm="sac") for k in range(3)]
    actor, _ = load_policy(export_ensemble(tmp_path / "ens.pt", paths))
    td = _observations(256)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        modes = actor(td.clone())["action"].numpy()
        np.testing.assert_allclose(modes, np.median(_each_member(paths, td), axis=0), atol=1e-5)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        torch.manual_seed(7)
        draws = actor.member_actions(td.clone())
        torch.manual_seed(7)
        again = actor.member_actions(td.clone())
        torch.manual_seed(8)
        other = actor.member_actions(td.clone())
    assert torch.equal(draws, again) and not torch.allclose(draws, other)  # a draw, seeded
    assert not torch.allclose(draws[0], draws[1])  # the members' own locations and scales
    low, high = torch.tensor([0.0, -1.0]), torch.tensor([1.0, 1.0])
    assert bool(((draws >= low) & (draws <= high)).all())


def test_an_ensemble_flies_as_one_policy(members, tmp_path):
    actor, world = load_policy(export_ensemble(tmp_path / "ens.pt", members))
    singles = [load_policy(p)[0] for p in members]

    def by_hand(td):  # each member called in turn, the median taken by NumPy
        acts = np.stack([m(td.clone())["action"].numpy() for m in singles])
        td["action"] = torch.as_tensor(np.median(acts, axis=0), dtype=torch.float32)
        return td

    a = fly_policy(actor, world, num_worlds=8, seed=3, disturbance=(10.0, 10.0, 5.0))
    b = fly_policy(by_hand, world, num_worlds=8, seed=3, disturbance=(10.0, 10.0, 5.0))
    assert a.outcome.tolist() == b.outcome.tolist()
    assert a.length.tolist() == b.length.tolist()
    assert torch.allclose(a.path_length, b.path_length, atol=1e-4)


@pytest.mark.parametrize("case, match", [
    ("one", "at least 2 member policies, got 1"),
    ("combine", "combine='vote'"),
    ("out_is_member", "is one of the members"),
    ("world", r"world.max_steps=80 but .* has 60"),
    ("network", r"network.hidden=\[32\] but .* has \[16\]"),
    ("algorithm", "algorithm='sac' but"),
    ("dqn", "a dqn policy"),
    ("nested", "already an ensemble of 2 policies"),
])
def test_bad_members_are_refused_by_name_and_nothing_is_written(members, tmp_path, case, match):
    paths, out, combine = list(members), tmp_path / "ens.pt", "median"
    if case == "one":
        paths = paths[:1]
    elif case == "combine":
        combine = "vote"
    elif case == "out_is_member":
        out = paths[1]
    elif case == "world":
        paths.append(_member(tmp_path / "w.pt", 5, world=UAVWorldConfig(
            observation_encoding="relative", max_steps=80)))
    elif case == "network":
        paths.append(_member(tmp_path / "n.pt", 5, network=NetworkConf(hidden=[32])))
    elif case == "algorithm":
        paths.append(_member(tmp_path / "a.pt", 5, algorithm="sac"))
    elif case == "dqn":
        paths = [_member(tmp_path / f"d{k}.pt", k, algorithm="dqn") for k in range(2)]
    elif case == "nested":
        paths = [export_ensemble(tmp_path / "inner.pt", paths[:2]), paths[2]]
    before = {p: p.read_bytes() for p in tmp_path.glob("*.pt")}
    with pytest.raises(ValueError, match=match):
        export_ensemble(out, paths, combine)
    assert {p: p.read_bytes() for p in tmp_path.glob("*.pt")} == before


def test_the_command_writes_the_file_and_names_bad_input_in_one_line(members, tmp_path, capsys):
    out = main(["--out", str(tmp_path / "ens.pt"), "--combine", "mean", *map(str, members)])
    assert load_policy(out)[0].combine == "mean"
    assert "3 policies, mean" in capsys.readouterr().out
    with pytest.raises(SystemExit) as err:
        main(["--out", str(tmp_path / "x.pt"), str(members[0]), str(tmp_path / "missing.pt")])
    assert str(err.value).startswith("error: ") and "missing.pt" in str(err.value)
    assert "\n" not in str(err.value) and not (tmp_path / "x.pt").exists()
