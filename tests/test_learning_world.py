"""The learning and exploiting worlds of a run, read from its config.yaml, and the sentence the
protocol and evaluation reports print about them."""

from __future__ import annotations

import pytest
import yaml

from uav_torchrl.evaluate.learning_world import (
    CLEAN,
    LearningWorld,
    format_sigmas,
    run_disturbances,
    run_learning_world,
    worlds_line,
)

NOISY = (15.0, 15.0, 7.5)
PAPER_EXPLOIT = (10.0, 10.0, 5.0)


def test_the_sigmas_come_from_the_config_and_missing_keys_from_the_schema(tmp_path):
    cfg = tmp_path / "config.yaml"
    cfg.write_text(yaml.safe_dump({"env": {"world": {"sigma_xdot": 15.0, "sigma_ydot": 14.0,
                                                     "sigma_psidot_deg": 7.5}},
                                   "trainer": {"exploit_sigma_xdot": 3.0}}))
    assert run_disturbances(cfg) == ((15.0, 14.0, 7.5), (3.0, 10.0, 5.0))
    cfg.write_text(yaml.safe_dump({"seed": 0}))
    assert run_disturbances(cfg) == (CLEAN, PAPER_EXPLOIT)
    assert run_disturbances(tmp_path / "absent.yaml") == (CLEAN, PAPER_EXPLOIT)


@pytest.mark.parametrize("sigmas, text", [(CLEAN, "clean"), (NOISY, "σ = 15 / 15 / 7.5°"),
                                          ((0.0, 0.0, 5.0), "σ = 0 / 0 / 5°")])
def test_format_sigmas(sigmas, text):
    assert format_sigmas(sigmas) == text


def test_an_all_clean_set_is_the_papers_protocol():
    line = worlds_line({"ddpg": {0: CLEAN, 1: CLEAN}, "dqn": {0: CLEAN}}, [PAPER_EXPLOIT] * 3)
    assert line == ("Learning world clean (the paper's protocol); exploiting stage disturbed, "
                    "σ = 10 / 10 / 5°.")
    assert worlds_line({"ddpg": {0: CLEAN}}, []) == "Learning world clean (the paper's protocol)."


def test_each_experiment_names_its_world_and_mixed_seeds_are_named():
    line = worlds_line({"robust_ddpg": {0: NOISY, 1: NOISY}, "td3": {0: CLEAN},
                        "robust_td3": {2: NOISY, 0: PAPER_EXPLOIT, 1: NOISY}},
                       [PAPER_EXPLOIT, PAPER_EXPLOIT])
    assert line.startswith("**Learning world disturbed**")
    assert "robust_ddpg: σ = 15 / 15 / 7.5°; td3: clean; " in line
    assert "robust_td3: σ = 10 / 10 / 5° (seed 0), σ = 15 / 15 / 7.5° (seeds 1, 2)." in line
    assert "**Mixed:** the seeds of robust_td3 learnt in different worlds" in line
    assert line.endswith("The exploiting stage disturbed, σ = 10 / 10 / 5°.")
    uniform = worlds_line({"robust_ddpg": {0: NOISY, 1: NOISY}}, [PAPER_EXPLOIT])
    assert "Mixed" not in uniform and "(seed" not in uniform


def test_a_randomised_learning_world_names_its_ranges(tmp_path):
    cfg = tmp_path / "config.yaml"
    cfg.write_text(yaml.safe_dump({"env": {"world": {
        "sigma_xdot": 15.0, "sigma_ydot": 15.0, "sigma_psidot_deg": 7.5,
        "threat_density_range": [0.1, 0.5], "moving_fraction_range": [0.0, 1.0]}}}))
    world = run_learning_world(cfg)
    assert world == LearningWorld(NOISY, (("threat_density_range", (0.1, 0.5)),
                                          ("moving_fraction_range", (0.0, 1.0))))
    assert str(world) == "σ = 15 / 15 / 7.5°, randomised worlds (density U(0.1, 0.5), moving share U(0, 1))"
    assert run_learning_world(tmp_path / "absent.yaml") == LearningWorld()
    line = worlds_line({"robust": {0: world, 1: world}, "td3": {0: CLEAN}}, [PAPER_EXPLOIT])
    assert line.startswith("**Learning world disturbed or randomised**")
    assert ("robust: σ = 15 / 15 / 7.5°, randomised worlds (density U(0.1, 0.5), moving share "
            "U(0, 1)); td3: clean.") in line
    # randomised but undisturbed is not the paper's protocol either
    calm = LearningWorld(CLEAN, world.ranges)
    assert worlds_line({"td3": {0: calm}}, []).startswith("**Learning world randomised**")
