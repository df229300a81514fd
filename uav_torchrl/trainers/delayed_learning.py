"""Delayed learning (paper Algorithm 1): a schedule of how many updates to make, and when.

Not to be confused with TD3's *delayed policy update* (the actor is updated once every ``d``
critic updates). Here *all* gradient steps are deferred while an episode runs; when it ends,
as many updates as it had steps are made, each on a fresh mini-batch. The update itself is
not here: it is passed in (an :class:`~uav_torchrl.trainers.Update`, or any callable
``update(n) -> {name: loss}``), and this hook only decides ``n``.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from fractions import Fraction
from typing import TYPE_CHECKING, Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives.utils import TargetNetUpdater
from torchrl.trainers import TrainerHookBase

from uav_torchrl.trainers.replay import TransitionReplay
from uav_torchrl.trainers.update import Update

if TYPE_CHECKING:  # pragma: no cover
    from torchrl.trainers import Trainer

__all__ = ["DelayedLearning"]


def _legacy_update(loss_module, optimizer, replay_buffer, *, batch_size, tau, target_updater,
                   target_update_interval, optimizer_intervals, clip_grad_norm, device) -> Update:
    """The :class:`Update` of the original ``DelayedLearning(loss, optimizer, buffer, ...)`` form."""
    if isinstance(optimizer, torch.optim.Optimizer):
        optimizer = [optimizer]
    names = list(optimizer) if isinstance(optimizer, Mapping) else [str(i) for i in range(len(optimizer))]
    intervals = [1] * len(names) if optimizer_intervals is None else list(optimizer_intervals)
    if len(intervals) != len(names) or any(
        isinstance(i, bool) or int(i) != i or i < 1 for i in intervals
    ):
        raise ValueError(f"optimizer_intervals must hold one integer >= 1 per optimizer "
                         f"({len(names)}), got {optimizer_intervals!r}")
    delays = {int(i) for i in intervals if i > 1}
    if len(delays) > 1:
        raise ValueError(f"optimizer_intervals: the delayed optimizers must share one interval "
                         f"(TD3's policy delay), got {optimizer_intervals!r}")
    return Update.for_loss(
        loss_module, optimizer, source=replay_buffer, batch_size=batch_size,
        tau=None if target_updater is not None else tau, target_updater=target_updater,
        target_update_interval=target_update_interval,
        policy_delay=delays.pop() if delays else 1,
        policy_optimizers=[n for n, i in zip(names, intervals) if i > 1],
        clip_grad_norm=clip_grad_norm, device=device,
    )


class DelayedLearning(TrainerHookBase):
    r"""The paper's delayed learning trick: when to learn and how much, as a hook or a callable.

    Call it once per collected batch (``[B, T]`` from a collector with ``B`` worlds, ``[T]``
    from an unbatched env): ``metrics = delayed(batch)``. It finds the episodes that ended in
    the batch (``done_key`` set), adds their lengths ``L`` to a backlog and asks the update
    for that many gradient steps at once (Algorithm 1: ``for l = 1, t`` after each episode).
    ``mode="step"`` disables the delay: one update per collected frame (plain DDPG).

    ``B > 1`` worlds finish episodes at different times. Every episode that ends in the batch
    contributes its full length (including steps collected in earlier batches); steps of
    episodes still running are *pending*. Over a run, updates = steps of finished episodes.

    Episode lengths come from ``step_count_key`` (``StepCounter``'s ``("next", "step_count")``)
    when the batch has it; otherwise from per-world running counters kept here, which assume
    the batch's *last* dim is time (collector layout) and the same worlds at every call.

    Two ways to build it:

    - ``DelayedLearning(update, mode=...)`` with an :class:`~uav_torchrl.trainers.Update` (or
      any callable ``update(n) -> {name: tensor}``): the update is composed, not rebuilt here.
    - ``DelayedLearning(loss_module, optimizer, replay_buffer, batch_size=..., tau=...,
      target_update_interval=..., ...)``: the original form; it builds the :class:`Update`
      of that loss (``Update.for_loss``), with ``optimizer_intervals`` for TD3's policy delay
      (e.g. ``(2, 1)`` for (actor, critic)) and ``target_updater=HardUpdate(...)`` for DQN's
      hard copies.

    Trainer usage: :meth:`register` adds the hook at ``"batch_process"`` (register the
    replay-buffer extension -- and, with the attack, the clean-observation restore -- *before*
    it, or set ``extend_buffer=True``), adds a ``"post_steps_log"`` hook returning the metrics,
    registers itself for checkpointing and sets ``trainer.optim_steps_per_batch = 0``.

    Keyword Args:
        mode: ``"episode"`` (delayed, the paper) or ``"step"`` (plain, no delay).
        replay_buffer: the buffer whose size gates learning (default: ``update.source``).
        done_key: end-of-episode flag in the batch. Default ``("next", "done")``.
        step_count_key: per-step episode step counter. Default ``("next", "step_count")``.
        max_updates_per_call: cap on updates per call; the rest stays in the backlog.
        min_buffer_size: if the buffer holds fewer items, the scheduled updates are dropped
            (counted in ``dropped_updates``). Default 1.
        extend_buffer: if ``True``, ``replay_buffer.extend(batch.reshape(-1))`` first (a
            :class:`TransitionReplay` gets the batch as it is and flattens only its keys).
        checkpoint_optimizers: include the update's optimizer states in :meth:`state_dict`.
        update_ratio: updates per scheduled step (the update-to-data ratio): ``1`` is
            Algorithm 1 (one update per step of a finished episode; per frame in ``"step"``
            mode); ``0.25`` makes one update per four steps. Fractional credit carries over
            between calls, so after ``n`` scheduled steps exactly ``floor(n * ratio)`` updates
            have been scheduled (the ratio is read as a fraction, no float drift).

    The original form also takes ``batch_size`` (paper 256), ``tau`` (0.01),
    ``target_update_interval`` (K = 200), ``target_updater``, ``clip_grad_norm``, ``device``
    and ``optimizer_intervals`` (see :class:`~uav_torchrl.trainers.Update`).
    """

    def __init__(
        self,
        update: Any,
        optimizer: torch.optim.Optimizer
        | Sequence[torch.optim.Optimizer]
        | Mapping[str, torch.optim.Optimizer]
        | None = None,
        replay_buffer: Any = None,
        *,
        mode: Literal["episode", "step"] = "episode",
        batch_size: int | None = 256,
        target_update_interval: int = 200,
        tau: float | None = 0.01,
        target_updater: TargetNetUpdater | None = None,
        done_key: NestedKey = ("next", "done"),
        step_count_key: NestedKey | None = ("next", "step_count"),
        max_updates_per_call: int | None = None,
        min_buffer_size: int = 1,
        clip_grad_norm: float | None = None,
        extend_buffer: bool = False,
        device: torch.device | str | None = None,
        checkpoint_optimizers: bool = True,
        optimizer_intervals: Sequence[int] | None = None,
        update_ratio: float = 1.0,
    ) -> None:
        if mode not in ("episode", "step"):
            raise ValueError(f"mode must be 'episode' or 'step', got {mode!r}")
        if isinstance(update_ratio, bool) or not (float(update_ratio) > 0
                                                  and float(update_ratio) < float("inf")):
            raise ValueError(f"update_ratio={update_ratio!r}: expected a finite number > 0")
        if max_updates_per_call is not None and max_updates_per_call < 1:
            raise ValueError(
                f"max_updates_per_call must be >= 1 or None, got {max_updates_per_call}"
            )
        if min_buffer_size < 0:
            raise ValueError(f"min_buffer_size must be >= 0, got {min_buffer_size}")
        if optimizer is not None:  # the original (loss, optimizer, buffer) form
            if replay_buffer is None:
                raise ValueError("DelayedLearning(loss, optimizer, replay_buffer): no replay_buffer")
            self.loss_module = update
            update = _legacy_update(
                update, optimizer, replay_buffer, batch_size=batch_size, tau=tau,
                target_updater=target_updater, target_update_interval=target_update_interval,
                optimizer_intervals=optimizer_intervals, clip_grad_norm=clip_grad_norm,
                device=device)
        elif not callable(update):
            raise TypeError(f"DelayedLearning needs an update (callable n -> metrics) or a loss "
                            f"module with optimizer and replay_buffer, got {update!r}")
        self.update = update
        self.replay_buffer = replay_buffer if replay_buffer is not None else getattr(update, "source", None)
        self.mode = mode
        self.done_key = done_key
        self.step_count_key = step_count_key
        self.max_updates_per_call = max_updates_per_call
        self.min_buffer_size = int(min_buffer_size)
        self.extend_buffer = bool(extend_buffer)
        self.checkpoint_optimizers = bool(checkpoint_optimizers)
        self.update_ratio = float(update_ratio)
        self._ratio = Fraction(self.update_ratio).limit_denominator(1_000_000)

        # counters (python ints: read once per call, never on the per-update hot path)
        self.updates_done = 0
        self.episodes_done = 0
        self.frames_seen = 0
        self.episode_steps_done = 0  # summed lengths of finished episodes
        self.pending_updates = 0  # scheduled, not yet performed (backlog)
        self.dropped_updates = 0
        self.scheduled_steps = 0  # steps (frames in "step" mode) the schedule has counted
        self._running: torch.Tensor | None = None  # per-world steps (fallback only)
        self.last_metrics: dict[str, float] = {}

    # -------------------------------------------------- the update's pieces
    @property
    def target_updates(self) -> int:
        return getattr(self.update, "target_updates", 0)

    @property
    def optimizers(self) -> list[torch.optim.Optimizer]:
        return list(getattr(self.update, "optimizers", {}).values())

    @property
    def target_updater(self) -> TargetNetUpdater | None:
        return getattr(self.update, "target_updater", None)

    # ------------------------------------------------------------ schedule
    @property
    def pending_steps(self) -> int:
        """Steps collected in episodes that have not ended yet."""
        return self.frames_seen - self.episode_steps_done

    def _finished(self, batch: TensorDictBase) -> tuple[int, int]:
        """(number of finished episodes, summed lengths) in ``batch`` (one host read)."""
        done = batch.get(self.done_key)
        done = done.reshape((*batch.batch_size, -1)).any(-1)
        step_count = (
            batch.get(self.step_count_key, None) if self.step_count_key is not None else None
        )
        if step_count is not None:
            sc = step_count.reshape((*batch.batch_size, -1))[..., 0]
            steps = torch.where(done, sc, torch.zeros_like(sc)).sum()
            n_episodes, steps = torch.stack([done.sum(), steps.to(torch.long)]).tolist()
            return n_episodes, steps
        if batch.batch_dims == 0:
            raise ValueError(
                "cannot find episode lengths in a batch with no time dim and no "
                f"{self.step_count_key!r} entry; add a StepCounter to the env"
            )
        t = done.shape[-1]
        world_shape = done.shape[:-1]
        running = self._running
        if running is None or running.shape != world_shape:
            running = torch.zeros(world_shape, dtype=torch.long, device=done.device)
        idx = torch.arange(t, device=done.device)
        last_done = torch.where(done, idx, torch.full_like(idx, -1)).amax(-1)
        any_done = last_done >= 0
        steps = torch.where(any_done, running.to(done.device) + last_done + 1, 0).sum()
        self._running = torch.where(any_done, t - 1 - last_done, running + t)
        n_episodes, steps = torch.stack([done.sum(), steps]).tolist()
        return n_episodes, steps

    def _frames(self, batch: TensorDictBase) -> int:
        mask = batch.get(("collector", "mask"), None)
        return int(mask.sum()) if mask is not None else batch.numel()

    def schedule(self, batch: TensorDictBase) -> int:
        """Book-keep ``batch`` and return the number of updates it adds to the backlog."""
        frames = self._frames(batch)
        self.frames_seen += frames
        n_episodes, steps = self._finished(batch)
        self.episodes_done += n_episodes
        self.episode_steps_done += steps
        before = self.scheduled_steps
        self.scheduled_steps += steps if self.mode == "episode" else frames
        new = self._owed(self.scheduled_steps) - self._owed(before)
        self.pending_updates += new
        return new

    def _owed(self, steps: int) -> int:
        """Updates owed for ``steps`` scheduled steps: ``floor(steps * ratio)``."""
        return steps * self._ratio.numerator // self._ratio.denominator

    # ------------------------------------------------------------- learning
    def run_updates(self, n: int | None = None) -> dict[str, float]:
        """Perform ``n`` (default: the whole backlog, capped) updates; return metrics."""
        n = self.pending_updates if n is None else min(int(n), self.pending_updates)
        if self.max_updates_per_call is not None:
            n = min(n, self.max_updates_per_call)
        if n > 0 and self.replay_buffer is not None and len(self.replay_buffer) < max(
                self.min_buffer_size, 1):
            self.dropped_updates += self.pending_updates
            self.pending_updates = 0
            n = 0
        target_before = self.target_updates
        losses = self.update(n) if n > 0 else {}
        self.updates_done += n
        self.pending_updates -= n
        metrics: dict[str, float] = {
            "updates": float(n),
            "target_updates": float(self.target_updates - target_before),
            "updates_total": float(self.updates_done),
            "pending_updates": float(self.pending_updates),
        }
        if losses:  # the burst's loss means, read from the device once
            values = torch.stack([torch.as_tensor(v).float().reshape(()) for v in losses.values()])
            metrics.update(zip(losses.keys(), values.tolist()))
        return metrics

    def on_batch(self, batch: TensorDictBase) -> dict[str, float]:
        """Process one collected batch: schedule, then learn. Returns the metrics.

        Metrics: ``updates`` (made now), ``target_updates`` (made now), ``episodes``
        (finished in the batch), ``updates_total``, ``pending_updates`` (backlog),
        ``pending_steps`` and the mean of each loss entry over the burst.
        """
        if self.extend_buffer:
            # TransitionReplay flattens only the keys it stores; a generic buffer gets it flat
            flat = isinstance(self.replay_buffer, TransitionReplay) or batch.batch_dims <= 1
            self.replay_buffer.extend(batch if flat else batch.reshape(-1))
        episodes_before = self.episodes_done
        self.schedule(batch)
        metrics = self.run_updates()
        metrics["episodes"] = float(self.episodes_done - episodes_before)
        metrics["pending_steps"] = float(self.pending_steps)
        self.last_metrics = metrics
        return metrics

    __call__ = on_batch

    # ------------------------------------------------------------- trainer
    def _batch_process_hook(self, batch: TensorDictBase) -> TensorDictBase:
        self.on_batch(batch)
        return batch

    def _log_hook(self, batch: TensorDictBase | None = None) -> dict[str, float]:
        return {f"delayed_learning/{k}": v for k, v in self.last_metrics.items()}

    def register(self, trainer: Trainer, name: str = "delayed_learning") -> None:
        """Hook into a ``torchrl.trainers.Trainer`` (see the class docstring)."""
        trainer.register_op("batch_process", self._batch_process_hook)
        trainer.register_op("post_steps_log", self._log_hook)
        trainer.register_module(name, self)
        trainer.optim_steps_per_batch = 0

    # --------------------------------------------------------------- state
    _COUNTERS = ("updates_done", "episodes_done", "frames_seen", "episode_steps_done",
                 "pending_updates", "dropped_updates", "scheduled_steps")

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {name: getattr(self, name) for name in self._COUNTERS}
        state["running"] = None if self._running is None else self._running.clone()
        state["last_metrics"] = dict(self.last_metrics)
        if hasattr(self.update, "state_dict"):
            state["update"] = self.update.state_dict(optimizers=self.checkpoint_optimizers)
        return state

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        for name in self._COUNTERS:
            if name == "scheduled_steps" and name not in state_dict:
                # written before the ratio existed (ratio 1): every scheduled step was an update
                value = sum(int(state_dict[k]) for k in ("updates_done", "pending_updates",
                                                         "dropped_updates"))
            else:
                value = int(state_dict[name])
            setattr(self, name, value)
        running = state_dict.get("running")
        self._running = None if running is None else running.clone()
        self.last_metrics = dict(state_dict.get("last_metrics", {}))
        update_state = state_dict.get("update")
        if update_state is None and "target_updates" in state_dict:  # pre-Update checkpoints
            update_state = {"updates_done": state_dict["updates_done"],
                            "target_updates": state_dict["target_updates"],
                            **{k: state_dict[k] for k in ("optimizers", "target_updater")
                               if k in state_dict}}
        if update_state is not None and hasattr(self.update, "load_state_dict"):
            self.update.load_state_dict(update_state)
