"""Rendering: frames (Figure 6 style), trajectory figures (Figure 8 style) and GIFs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from uav_torchrl.envs import Scenario, UAVWorldEnv
from uav_torchrl.envs.recording import fly_episode, save_episode_gif, write_gif
from uav_torchrl.envs.render import plot_trajectory, render_frame


def _red_pixels(frame: np.ndarray) -> int:
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(((r > 180) & (g < 90) & (b < 90)).sum())


def _blue_beam_pixels(frame: np.ndarray) -> int:
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(((b > 200) & (r < 140) & (g > 100) & (g < 170)).sum())


def _env(threat_ahead: bool) -> UAVWorldEnv:
    centre = [0.0, 25.0] if threat_ahead else [100.0, -150.0]
    scenario = Scenario(threat_centers=[centre], threat_radii=[8.0], start=[0.0, 0.0],
                        target=[0.0, -150.0], start_heading=np.pi / 2)
    return UAVWorldEnv(scenario=scenario, seed=0)


def test_frame_shape_dtype_and_size() -> None:
    env = UAVWorldEnv(batch_size=2, seed=0)
    td = env.reset()
    frame = env.render(td, 1)
    assert frame.shape == (600, 450, 3) and frame.dtype == np.uint8
    small = env.render(td, 0, size=(200, 160))
    assert small.shape == (200, 160, 3)


def test_red_beams_iff_something_in_range() -> None:
    env = _env(threat_ahead=True)
    td = env.reset()
    assert (td["ranges"] < env.config.sensor_range).any()
    hit = env.render(td, 0, show_info=False)
    assert _red_pixels(hit) > 50

    env = _env(threat_ahead=False)
    td = env.reset()
    assert (td["ranges"] == env.config.sensor_range).all()
    clear = env.render(td, 0, show_info=False)
    assert _red_pixels(clear) == 0
    assert _blue_beam_pixels(clear) > 50


def test_render_frame_accepts_numpy_world_and_checks_ranges() -> None:
    env = _env(threat_ahead=True)
    td = env.reset()
    world = {k: v[0].numpy() for k, v in td["state"].items()}
    frame = render_frame(world, td["ranges"][0].numpy(), env.config, size=(120, 90),
                         trail=np.zeros((3, 2)))
    assert frame.shape == (120, 90, 3)
    with pytest.raises(ValueError):
        render_frame(world, np.zeros(5), env.config)


def test_trajectory_png(tmp_path) -> None:
    env = UAVWorldEnv(batch_size=3, seed=2)
    rollout, _ = fly_episode(env, None, index=1, max_steps=25)
    assert rollout.batch_size == torch.Size([len(rollout)]) and len(rollout) <= 25
    path = tmp_path / "sub" / "trajectory.png"
    fig = plot_trajectory(rollout, env.config, threats=rollout[-1]["next", "state"], path=path)
    assert path.exists() and Image.open(path).size[0] > 100
    assert fig.axes  # main axes + colour bar
    # explicit threat arrays, and a batched [B, T] env.rollout
    td = env.rollout(10, break_when_any_done=False)
    st = td[0, -1]["next", "state"]
    fig = plot_trajectory(td, env.config, threats=(st["threat_centres"], st["threat_radii"]),
                          arrows=False)
    assert len(fig.axes) == 2


def test_gif_has_several_frames(tmp_path) -> None:
    env = UAVWorldEnv(batch_size=2, seed=0, num_threats=3)

    def policy(td):
        td["action"] = torch.tensor([[0.5, 0.0]]).expand(2, 2).clone()
        return td

    path = save_episode_gif(env, policy, tmp_path / "ep.gif", max_steps=4, index=1,
                            size=(150, 120))
    with Image.open(path) as im:
        assert im.n_frames > 1
        assert im.size == (120, 150)
    frames = [np.zeros((10, 12, 3), np.uint8), np.full((10, 12, 3), 255, np.uint8)]
    with Image.open(write_gif(frames, tmp_path / "two.gif", fps=5)) as im:
        assert im.n_frames == 2


def test_demo_writes_pictures(tmp_path, capsys) -> None:
    from uav_torchrl.controllers import heuristic_policy
    from uav_torchrl.demo import main

    result = main(["--out", str(tmp_path), "--seed", "1", "--max-steps", "6",
                   "--frame-every", "3"])
    for name in ("frame.png", "trajectory.png", "episode.gif"):
        assert (tmp_path / name).exists()
    assert result["steps"] <= 6 and "outcome" in capsys.readouterr().out
    # the heuristic is vectorised: one call for a batch of worlds, actions in bounds
    env = UAVWorldEnv(batch_size=5, seed=0)
    td = heuristic_policy(env)(env.reset())
    assert td["action"].shape == (5, 2) and env.action_spec.is_in(td["action"])
    env_d = UAVWorldEnv(batch_size=5, seed=0, discrete_actions=True)
    td = heuristic_policy(env_d)(env_d.reset())
    assert env_d.action_spec.is_in(td["action"])


def test_render_draws_world_0_by_default_and_refuses_what_has_no_state() -> None:
    env = UAVWorldEnv(batch_size=2, seed=0)
    td = env.reset()
    first = env.render(td, show_info=False)
    assert np.array_equal(first, env.render(td, 0, show_info=False))
    assert not np.array_equal(first, env.render(td, 1, show_info=False))
    for bad, name in (({"state": td["state"]}, "dict"), (td.exclude("state"), "TensorDict")):
        with pytest.raises(TypeError) as err:
            env.render(bad)
        assert str(err.value) == (
            "UAVWorldEnv.render(tensordict, index=0): pass the tensordict returned by reset() "
            f"(or step()['next']), whose 'state' is drawn; got {name}")


def test_render_without_ranges_senses_the_world_again_border_included() -> None:
    """``output_kinematics=False`` leaves ``ranges`` out: the frame senses the drawn world
    itself, and must draw what the env sensed (here the east border, 20 m ahead)."""
    scenario = Scenario(threat_centers=[], threat_radii=[], start=[130.0, 0.0], target=[0.0, 150.0],
                        start_heading=0.0)
    with_ranges = UAVWorldEnv(scenario=scenario, seed=0)
    without = UAVWorldEnv(scenario=scenario, seed=0, output_kinematics=False)
    td, bare = with_ranges.reset(), without.reset()
    assert "ranges" not in bare.keys() and float(td["ranges"].min()) < 25.0
    frame = with_ranges.render(td, show_info=False)
    assert _red_pixels(frame) > 50  # the border is in range: red beams
    assert np.array_equal(without.render(bare, show_info=False), frame)
