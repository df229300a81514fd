"""Flying one episode of a ``UAVWorldEnv`` for pictures, and writing frames as an animated GIF.

* :func:`fly_episode` -- fly one episode with a policy, following one world: its rollout and,
  optionally, its frames (:func:`~uav_torchrl.envs.render.render_frame` via ``env.render``).
* :func:`write_gif` -- frames as a looping GIF (Pillow).
* :func:`save_episode_gif` -- both: one episode straight to a GIF file.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Sequence

import numpy as np

from uav_torchrl.envs.render import to_numpy

__all__ = ["fly_episode", "save_episode_gif", "write_gif"]


def _random_policy(env) -> Callable:
    def policy(td):
        td.set("action", env.action_spec.rand())
        return td

    return policy


def fly_episode(
    env,
    policy: Callable | None = None,
    *,
    index: int = 0,
    max_steps: int | None = None,
    render: bool = False,
    frame_every: int = 1,
    size: tuple[int, int] = (600, 450),
    reset: Any = True,
):
    """Fly one episode in world ``index`` of a (batched) ``UAVWorldEnv``.

    Args:
        env: a :class:`~uav_torchrl.envs.UAVWorldEnv` (``B`` worlds; all are stepped, only world
            ``index`` is followed; no auto-reset: ``rollout[-1]["next", "state"]`` is the final
            world).
        policy: ``TensorDictModule`` or callable ``td -> td`` writing ``"action"`` for the whole
            batch; None: uniform random actions from ``env.action_spec``. Run under
            ``torch.no_grad()``; the exploration type is the caller's business.
        max_steps: stop after this many steps (default ``config.max_steps``).
        render: also return frames of world ``index`` (start frame + every ``frame_every``-th
            step + the final frame), each ``uint8 [H, W, 3]`` of ``size``.
        reset: reset the env first; or a tensordict (from ``reset()`` / ``step()["next"]``) to
            continue from.

    Returns:
        ``(rollout, frames)``: ``rollout`` a TensorDict ``[T]`` of world ``index`` with the
        usual ``(..., ("next", ...))`` layout (like ``env.rollout``), ``frames`` a list.
    """
    import torch
    from torchrl.envs.utils import step_mdp

    policy = policy if policy is not None else _random_policy(env)
    max_steps = env.config.max_steps if max_steps is None else int(max_steps)
    frames: list[np.ndarray] = []
    trail: list[np.ndarray] = []
    steps = []
    with torch.no_grad():
        if reset is True:
            td = env.reset()
        elif reset is False:
            raise TypeError("fly_episode(reset=False): pass the tensordict to continue from "
                            "as reset=td (the worlds live in the tensordict)")
        else:
            td = reset
        trail.append(to_numpy(td["position"][index]).astype(np.float64))
        if render:
            frames.append(env.render(td, index, size=size))
        for t in range(max_steps):
            td = policy(td)
            td = env.step(td)
            steps.append(td[index].clone())
            trail.append(to_numpy(td["next", "position"][index]).astype(np.float64))
            done = bool(td["next", "done"][index].any())
            if render and (done or t == max_steps - 1 or (t + 1) % max(1, frame_every) == 0):
                frames.append(env.render(td["next"], index, size=size, trail=np.stack(trail)))
            if done:
                break
            td = step_mdp(td)
    rollout = torch.stack(steps, 0) if steps else None
    return rollout, frames


def write_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, *, fps: float = 10,
              hold_last: float = 1.0) -> str:
    """Write ``uint8 [H, W, 3]`` frames as an animated GIF (looping) via Pillow; return the path.

    ``hold_last``: seconds the final frame stays on screen.
    """
    from PIL import Image

    if not frames:
        raise ValueError("write_gif: no frames")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    arrays = [np.asarray(f, dtype=np.uint8) for f in frames]
    images = [Image.fromarray(a) for a in arrays]
    # one shared palette (from up to 8 frames spread over the episode) keeps colours stable
    # between frames and the file small
    pick = np.unique(np.linspace(0, len(arrays) - 1, min(8, len(arrays))).astype(int))
    pal = Image.fromarray(np.concatenate([arrays[i] for i in pick], axis=0)).quantize(
        colors=128, method=Image.Quantize.MEDIANCUT)
    images = [im.quantize(palette=pal, dither=Image.Dither.NONE) for im in images]
    ms = max(20, int(round(1000.0 / fps)))
    durations = [ms] * len(images)
    durations[-1] = max(ms, int(1000 * hold_last))
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0,
                   optimize=False, disposal=1)
    return str(path)


def save_episode_gif(
    env,
    policy: Callable | None,
    path: str | os.PathLike,
    *,
    max_steps: int | None = None,
    index: int = 0,
    fps: float = 10,
    frame_every: int = 1,
    size: tuple[int, int] = (600, 450),
) -> str:
    """Fly one episode in world ``index`` with ``policy`` (see :func:`fly_episode`; None: random
    actions) and write it as an animated GIF at ``path``; return the path.

    With the default ``dt = 0.1`` s, ``fps = 10 / frame_every`` plays in real time.
    """
    _, frames = fly_episode(env, policy, index=index, max_steps=max_steps, render=True,
                            frame_every=frame_every, size=size)
    return write_gif(frames, path, fps=fps)
