"""n-step TD targets drawn from a :class:`~uav_torchrl.trainers.TransitionReplay` of collector batches.

A collector over ``B`` worlds yields ``[B, T]`` batches and the replay stores each row-major
(its :attr:`~uav_torchrl.trainers.TransitionReplay.stream_layout`), so the step after write
index ``w`` in the same world is the next row inside a batch and, after a batch's last step,
the same world's first row of the next batch. The window of a sampled transition follows by
index arithmetic on the stored one-step rows: no trajectory copy, no state beyond the buffer's
own (a checkpointed buffer resumes the same targets), and ``n`` may change between updates.

For a sampled ``(s_t, a_t)`` the window covers the next ``m <= n`` steps of its world; it ends
after the first step that is done (terminated or truncated), or at the newest stored row:

    reward = sum_{i < m} gamma^i r_{t+i},   ("next", *) = the entries of step t + m - 1
    (next observation s_{t+m}, its terminated / done / truncated),   steps_to_next_obs = m,

so ``r + gamma^m (1 - terminated) V'(s_{t+m})`` is the target, as TorchRL's
``MultiStepTransform`` writes it and its value estimators read ``steps_to_next_obs``.
``MultiStepTransform`` itself computes the windows when a batch is stored and keeps the last
``n`` steps in an attribute no checkpoint holds; here nothing needs to be held.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.utils import NestedKey

from uav_torchrl.trainers.replay import TransitionReplay

__all__ = ["n_step_batch", "STEPS_KEY"]

#: the entry giving each target's number of discounted steps (TorchRL's key)
STEPS_KEY = "steps_to_next_obs"


def n_step_batch(replay: TransitionReplay, index: torch.Tensor, n_steps: int, gamma: float,
                 keys: Sequence[NestedKey] | None = None, *,
                 reward_key: NestedKey = ("next", "reward"),
                 done_key: NestedKey = ("next", "done")) -> dict[NestedKey, torch.Tensor]:
    """The ``n_steps`` mini-batch of the rows in storage slots ``index`` (``[N]``).

    Returns ``{key: [N, ...]}`` for ``keys`` (default: every stored key) plus
    :data:`STEPS_KEY` (``[N, 1]`` integers, the shape of a ``[N, 1]`` reward): root entries
    from the sampled row, ``reward_key`` the discounted sum over the window, the other
    ``"next"`` entries from the window's last row. ``n_steps=1`` gives the stored rows.
    """
    if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps={n_steps!r}: expected an integer >= 1")
    layout = replay.stream_layout
    if layout is None:
        raise ValueError("n-step targets need a replay extended only with collector batches of "
                         "one [worlds, steps] shape (TransitionReplay.stream_layout is None)")
    keys = list(replay.keys if keys is None else keys)
    worlds, steps = layout
    period = worlds * steps  # rows per stored batch
    written, capacity = replay.rows_written, replay.capacity
    newest = written - 1
    first = newest - (newest - index) % capacity  # the write index of each sampled slot
    pair = [reward_key, done_key]
    rows = replay.gather(first % capacity, pair)
    reward, done = rows[reward_key], rows[done_key]  # gathered rows are copies
    lead = reward.shape[:1]

    def flat(mask: torch.Tensor) -> torch.Tensor:
        return mask.reshape(lead + (-1,)).any(-1)

    alive = ~flat(done)
    last = first.clone()
    window = torch.ones_like(first)
    cur = first
    discount = 1.0
    for _ in range(1, int(n_steps)):  # over the window's steps; every transition at once
        pos = cur % steps  # the time step inside its stored batch (batches start at 0 mod period)
        cur = cur + torch.where(pos < steps - 1, 1, period - steps + 1)
        alive = alive & (cur < written)
        discount *= gamma
        step = replay.gather(torch.where(alive, cur, last) % capacity, pair)
        mask = alive.reshape(lead + (1,) * (reward.dim() - 1))
        reward = reward + torch.where(mask, discount * step[reward_key], 0.0)
        last = torch.where(alive, cur, last)
        window = window + alive.long()
        alive = alive & ~flat(step[done_key])
    root = [k for k in keys if not (isinstance(k, tuple) and k[0] == "next")]
    nxt = [k for k in keys if k not in root and k != reward_key]
    out = replay.gather(first % capacity, root)
    out.update(replay.gather(last % capacity, nxt))
    if reward_key in keys:
        out[reward_key] = reward
    out[STEPS_KEY] = window.reshape(lead + (1,) * (reward.dim() - 1))
    return out
