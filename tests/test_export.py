"""``load_policy``'s worlds: a policy learnt in a disturbed world is handed back with the
evaluation world (no motion disturbances), and its learning world on request."""

from __future__ import annotations

import pytest
import torch
from _configs import compose_config, fast_overrides

from uav_torchrl.pipeline import load_policy, train
from uav_torchrl.pipeline.flights import fly_policy

SIGMAS = ("sigma_xdot", "sigma_ydot", "sigma_psidot_deg")


@pytest.fixture(scope="module")
def disturbed_policy(tmp_path_factory):
    """``policy.pt`` of a seconds-long DDPG run learnt under ``+settings=disturbed_learning``."""
    run = tmp_path_factory.mktemp("disturbed") / "run"
    cfg = compose_config("+experiment=ddpg", "+settings=disturbed_learning",
                         *fast_overrides(max_steps=20, learning_episodes=2, exploiting_episodes=0),
                         f"output_dir={run}")
    learnt = tuple(float(cfg.env.world[k]) for k in SIGMAS)
    assert learnt == (15.0, 15.0, 7.5)
    return train(cfg).run_dir / "policy.pt", learnt


def _sigmas(world) -> tuple[float, ...]:
    return tuple(getattr(world, k) for k in SIGMAS)


def _same_flights(a, b) -> bool:
    return all(torch.equal(getattr(a, k), getattr(b, k)) for k in ("outcome", "length", "path_length"))


def test_a_policy_flown_as_loaded_flies_the_clean_evaluation_world(disturbed_policy):
    path, learnt = disturbed_policy
    actor, world = load_policy(path)
    assert _sigmas(world) == (0.0, 0.0, 0.0)
    # flown as loaded = flown with the disturbances switched off, not at the learning sigmas
    as_loaded = fly_policy(actor, world, num_worlds=8, seed=3)
    assert _same_flights(as_loaded, fly_policy(actor, world, num_worlds=8, seed=3, disturbance=(0, 0, 0)))
    assert not _same_flights(as_loaded, fly_policy(actor, world, num_worlds=8, seed=3, disturbance=learnt))


def test_the_learning_world_comes_back_on_request_with_its_disturbances(disturbed_policy):
    path, learnt = disturbed_policy
    actor, evaluation = load_policy(path)
    learnt_actor, learning = load_policy(path, world="learning")
    assert _sigmas(learning) == learnt
    # the two worlds differ only in the disturbances; the policy is the same
    assert {k: v for k, v in vars(learning).items() if k not in SIGMAS} == \
        {k: v for k, v in vars(evaluation).items() if k not in SIGMAS}
    a, b = actor.state_dict(), learnt_actor.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="world='disturbed': expected one of"):
        load_policy(path, world="disturbed")
