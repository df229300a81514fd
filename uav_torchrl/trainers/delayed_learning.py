"""Delayed learning (paper Algorithm 1): learn in bursts when episodes end.

Not to be confused with TD3's *delayed policy update* (the actor is updated once every
``d`` critic updates).  Here *all* gradient steps -- actor and critic alike -- are
deferred while an episode runs; when it ends, as many updates as it had steps are made,
each on a fresh mini-batch, and the target networks are soft-updated every ``K`` updates.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives.utils import SoftUpdate, TargetNetUpdater
from torchrl.trainers import TrainerHookBase

if TYPE_CHECKING:  # pragma: no cover
    from torchrl.trainers import Trainer

__all__ = ["DelayedLearning"]


def _as_optimizers(
    optimizer: torch.optim.Optimizer
    | Sequence[torch.optim.Optimizer]
    | Mapping[str, torch.optim.Optimizer],
) -> list[torch.optim.Optimizer]:
    if isinstance(optimizer, torch.optim.Optimizer):
        return [optimizer]
    if isinstance(optimizer, Mapping):
        opts = list(optimizer.values())
    else:
        opts = list(optimizer)
    if not opts or not all(isinstance(o, torch.optim.Optimizer) for o in opts):
        raise ValueError(f"optimizer must be one or more torch optimizers, got {optimizer!r}")
    return opts


class DelayedLearning(TrainerHookBase):
    r"""The paper's delayed learning trick as a TorchRL trainer hook or a plain callable.

    Call it once per collected batch (``[B, T]`` from a collector with ``B`` worlds, ``[T]``
    from an unbatched env): ``metrics = delayed(batch)``.  It finds the episodes that
    ended in the batch (``done_key`` set), adds their lengths ``L`` to a backlog, and makes
    that many updates at once.  Each update: sample ``batch_size`` transitions from the
    replay buffer, run the loss, back-propagate the sum of its ``"loss*"`` entries, step
    every optimizer; after every ``target_update_interval``-th update (global count) the
    target updater steps once (``SoftUpdate(tau)``: ``theta' <- tau theta + (1-tau) theta'``).

    ``B > 1`` worlds.  Worlds finish episodes at different times.  Every episode that
    ends in the batch contributes its full length ``L`` (including steps collected in
    earlier batches); steps of episodes still running are *pending* and are learnt from
    when their episode ends.  So over a run, updates = total steps of finished episodes,
    the paper's ``for l = 1, t`` once per episode, executed as one burst per batch.
    The burst happens after the whole batch was collected: with ``frames_per_batch``
    equal to ``B`` (one vector step per call) this is "when the episode ends".

    Episode lengths come from ``step_count_key`` (``StepCounter``'s
    ``("next", "step_count")`` at the done step) when the batch has it; otherwise from
    per-world running step counters kept here, which assume the batch's *last* dim is time
    (collector layout) and the same worlds in the same order at every call.

    ``mode="step"`` disables the delay: updates = frames in the batch (plain DDPG, one
    update per env step), with the same sampling, loss and target-update logic.

    Works with any TorchRL loss whose output has ``"loss*"`` entries (``DDPGLoss``,
    ``TD3Loss``, ``SACLoss``, ``DQNLoss``, ...).  TorchRL's actor losses use detached
    critic parameters, so one backward of the summed loss followed by all optimizer steps
    is equivalent to separate actor / critic updates.  TD3's delayed policy update (another
    idea) is available through ``optimizer_intervals``; ``DQNLoss`` wants ``target_updater=HardUpdate(
    loss, value_network_update_interval=1)`` for a hard copy every ``K`` updates.

    Trainer usage: :meth:`register` adds the hook at ``"batch_process"`` (register the
    replay-buffer extension -- and, with the attack, the clean-observation restore --
    *before* it, or set ``extend_buffer=True``), adds a ``"post_steps_log"`` hook
    returning the metrics, registers itself for checkpointing and sets
    ``trainer.optim_steps_per_batch = 0`` so the trainer's own optimisation loop is idle:
    this hook does its own optimisation.

    Args:
        loss_module: TorchRL loss module.
        optimizer: one optimizer, or a sequence / mapping of them (e.g. separate actor
            and critic optimisers); all are stepped at every update.
        replay_buffer: source of mini-batches (``sample(batch_size)``).

    Keyword Args:
        batch_size: mini-batch size ``N`` (paper 256); ``None`` uses the buffer's own.
        mode: ``"episode"`` (delayed, the paper) or ``"step"`` (plain, no delay).
        target_update_interval: ``K``, updates between two target-updater steps (paper 200).
        tau: soft-update factor when ``target_updater`` is not given (paper 0.01);
            ``None`` means no target update.
        target_updater: a TorchRL ``TargetNetUpdater`` (overrides ``tau``).
        done_key: end-of-episode flag in the batch. Default ``("next", "done")``.
        step_count_key: per-step episode step counter. Default ``("next", "step_count")``.
        max_updates_per_call: cap on updates per call; the rest stays in the backlog.
        min_buffer_size: if the buffer holds fewer items, the scheduled updates are
            dropped (counted in ``dropped_updates``). Default 1.
        clip_grad_norm: max global grad norm over the optimizers' params (``None``: off).
        extend_buffer: if ``True``, ``replay_buffer.extend(batch.reshape(-1))`` first.
        device: move sampled mini-batches to this device.
        checkpoint_optimizers: include optimizer and target-updater states in
            :meth:`state_dict`.
        optimizer_intervals: one integer per optimizer: optimizer ``i`` steps only at
            every ``optimizer_intervals[i]``-th update (its gradients are discarded at the
            others). This is how TD3's *delayed policy update* is expressed, e.g. ``(2, 1)``
            for (actor, critic) optimisers; default: every optimizer at every update.
    """

    def __init__(
        self,
        loss_module: torch.nn.Module,
        optimizer: torch.optim.Optimizer
        | Sequence[torch.optim.Optimizer]
        | Mapping[str, torch.optim.Optimizer],
        replay_buffer: Any,
        *,
        batch_size: int | None = 256,
        mode: Literal["episode", "step"] = "episode",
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
    ) -> None:
        if mode not in ("episode", "step"):
            raise ValueError(f"mode must be 'episode' or 'step', got {mode!r}")
        if batch_size is not None and (isinstance(batch_size, bool) or batch_size < 1):
            raise ValueError(f"batch_size must be >= 1 or None, got {batch_size}")
        if isinstance(target_update_interval, bool) or target_update_interval < 1:
            raise ValueError(
                f"target_update_interval must be >= 1, got {target_update_interval}"
            )
        if tau is not None and not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {tau}")
        if max_updates_per_call is not None and max_updates_per_call < 1:
            raise ValueError(
                f"max_updates_per_call must be >= 1 or None, got {max_updates_per_call}"
            )
        if min_buffer_size < 0:
            raise ValueError(f"min_buffer_size must be >= 0, got {min_buffer_size}")
        if clip_grad_norm is not None and not clip_grad_norm > 0:
            raise ValueError(f"clip_grad_norm must be > 0 or None, got {clip_grad_norm}")
        self.loss_module = loss_module
        self.optimizers = _as_optimizers(optimizer)
        intervals = [1] * len(self.optimizers) if optimizer_intervals is None else list(optimizer_intervals)
        if len(intervals) != len(self.optimizers) or any(
            isinstance(i, bool) or int(i) != i or i < 1 for i in intervals
        ):
            raise ValueError(
                f"optimizer_intervals must hold one integer >= 1 per optimizer "
                f"({len(self.optimizers)}), got {optimizer_intervals!r}"
            )
        self.optimizer_intervals = [int(i) for i in intervals]
        self.replay_buffer = replay_buffer
        self.batch_size = batch_size
        self.mode = mode
        self.target_update_interval = int(target_update_interval)
        self.tau = tau
        if target_updater is None and tau is not None:
            target_updater = SoftUpdate(loss_module, tau=tau)
        self.target_updater = target_updater
        self.done_key = done_key
        self.step_count_key = step_count_key
        self.max_updates_per_call = max_updates_per_call
        self.min_buffer_size = int(min_buffer_size)
        self.clip_grad_norm = clip_grad_norm
        self.extend_buffer = bool(extend_buffer)
        self.device = device
        self.checkpoint_optimizers = bool(checkpoint_optimizers)

        # counters (python ints: read once per call, never on the per-update hot path)
        self.updates_done = 0
        self.target_updates = 0
        self.episodes_done = 0
        self.frames_seen = 0
        self.episode_steps_done = 0  # summed lengths of finished episodes
        self.pending_updates = 0  # scheduled, not yet performed (backlog)
        self.dropped_updates = 0
        self._running: torch.Tensor | None = None  # per-world steps (fallback only)
        self.last_metrics: dict[str, float] = {}

    # ------------------------------------------------------------ schedule
    @property
    def pending_steps(self) -> int:
        """Steps collected in episodes that have not ended yet."""
        return self.frames_seen - self.episode_steps_done

    def _finished(self, batch: TensorDictBase) -> tuple[int, int]:
        """(number of finished episodes, summed lengths) in ``batch``."""
        done = batch.get(self.done_key)
        done = done.reshape((*batch.batch_size, -1)).any(-1)
        n_episodes = int(done.sum())
        step_count = (
            batch.get(self.step_count_key, None) if self.step_count_key is not None else None
        )
        if step_count is not None:
            sc = step_count.reshape((*batch.batch_size, -1))[..., 0]
            return n_episodes, int(torch.where(done, sc, torch.zeros_like(sc)).sum())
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
        return n_episodes, int(steps)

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
        new = steps if self.mode == "episode" else frames
        self.pending_updates += new
        return new

    # -------------------------------------------------------------- update
    def _params(self) -> Iterable[torch.Tensor]:
        for opt in self.optimizers:
            for group in opt.param_groups:
                yield from group["params"]

    def _update(self) -> TensorDictBase:
        sample = (
            self.replay_buffer.sample(self.batch_size)
            if self.batch_size is not None
            else self.replay_buffer.sample()
        )
        if self.device is not None:
            sample = sample.to(self.device)
        for opt in self.optimizers:
            opt.zero_grad(set_to_none=True)
        losses = self.loss_module(sample)
        loss_keys = [k for k in losses.keys() if isinstance(k, str) and k.startswith("loss")]
        if not loss_keys:
            raise RuntimeError(f"the loss module returned no 'loss*' entry: {list(losses.keys())}")
        total = sum(losses.get(k) for k in loss_keys)
        total.backward()
        if self.clip_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(list(self._params()), self.clip_grad_norm)
        step_number = self.updates_done + 1
        for opt, every in zip(self.optimizers, self.optimizer_intervals):
            if step_number % every == 0:
                opt.step()
        for opt in self.optimizers:
            opt.zero_grad(set_to_none=True)
        update_priority = getattr(self.replay_buffer, "update_tensordict_priority", None)
        if update_priority is not None:
            update_priority(sample)
        self.updates_done += 1
        if self.target_updater is not None and self.updates_done % self.target_update_interval == 0:
            self.target_updater.step()
            self.target_updates += 1
        return losses.select(*loss_keys).detach()

    def run_updates(self, n: int | None = None) -> dict[str, float]:
        """Perform ``n`` (default: the whole backlog, capped) updates; return metrics."""
        n = self.pending_updates if n is None else min(int(n), self.pending_updates)
        if self.max_updates_per_call is not None:
            n = min(n, self.max_updates_per_call)
        if n > 0 and len(self.replay_buffer) < max(self.min_buffer_size, 1):
            self.dropped_updates += self.pending_updates
            self.pending_updates = 0
            n = 0
        target_before = self.target_updates
        sums: dict[str, torch.Tensor] = {}
        for _ in range(n):
            losses = self._update()
            self.pending_updates -= 1
            for k, v in losses.items():
                sums[k] = sums[k] + v if k in sums else v.clone()
        metrics: dict[str, float] = {
            "updates": float(n),
            "target_updates": float(self.target_updates - target_before),
            "updates_total": float(self.updates_done),
            "pending_updates": float(self.pending_updates),
        }
        for k, v in sums.items():
            metrics[k] = float(v.float().mean() / n)
        return metrics

    def on_batch(self, batch: TensorDictBase) -> dict[str, float]:
        """Process one collected batch: schedule, then learn. Returns the metrics.

        Metrics: ``updates`` (made now), ``target_updates`` (made now), ``episodes``
        (finished in the batch), ``updates_total``, ``pending_updates`` (backlog),
        ``pending_steps`` and the mean of each ``loss*`` entry over the burst.
        """
        if self.extend_buffer:
            self.replay_buffer.extend(batch.reshape(-1))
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
    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "updates_done": self.updates_done,
            "target_updates": self.target_updates,
            "episodes_done": self.episodes_done,
            "frames_seen": self.frames_seen,
            "episode_steps_done": self.episode_steps_done,
            "pending_updates": self.pending_updates,
            "dropped_updates": self.dropped_updates,
            "running": None if self._running is None else self._running.clone(),
            "last_metrics": dict(self.last_metrics),
        }
        if self.checkpoint_optimizers:
            state["optimizers"] = [opt.state_dict() for opt in self.optimizers]
            if self.target_updater is not None and hasattr(self.target_updater, "state_dict"):
                state["target_updater"] = self.target_updater.state_dict()
        return state

    def load_state_dict(self, state_dict: Mapping[str, Any]) -> None:
        for name in (
            "updates_done",
            "target_updates",
            "episodes_done",
            "frames_seen",
            "episode_steps_done",
            "pending_updates",
            "dropped_updates",
        ):
            setattr(self, name, int(state_dict[name]))
        running = state_dict.get("running")
        self._running = None if running is None else running.clone()
        self.last_metrics = dict(state_dict.get("last_metrics", {}))
        if "optimizers" in state_dict:
            if len(state_dict["optimizers"]) != len(self.optimizers):
                raise ValueError(
                    f"state has {len(state_dict['optimizers'])} optimizer states, "
                    f"this hook has {len(self.optimizers)} optimizers"
                )
            for opt, s in zip(self.optimizers, state_dict["optimizers"]):
                opt.load_state_dict(s)
        if "target_updater" in state_dict and self.target_updater is not None:
            self.target_updater.load_state_dict(state_dict["target_updater"])
