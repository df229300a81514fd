"""The tensordict a collector steps next, for checkpoints that continue a run mid-episode."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform
from torchrl.envs.utils import step_mdp

__all__ = ["NextInput"]


class NextInput(Transform):
    """Last transform of the env a collector steps: rebuilds the tensordict it steps next.

    A TorchRL collector keeps the input of its next step (the last step's outputs moved to the
    root by ``step_mdp``, the finished worlds reset) to itself. To continue a run exactly from a
    checkpoint, :meth:`next_input` rebuilds it from what this transform sees through the public
    transform hooks: the last step's input and output (``_step``) and the last reset's output
    (``_reset``), combined as ``EnvBase.step_and_maybe_reset`` combines them (``step_mdp``, then
    the reset rows merged with ``TensorDict.where`` on ``done``). It holds references only
    (nothing is copied on the step path). Put it last, so that it sees every transform's keys.

    Restore with the collector's public reset::

        td = carry.next_input()                                          # at checkpoint time
        collector.reset(tensordict=NextInput.as_reset_input(td))         # on resume

    With an all-false ``"_reset"`` mask TorchRL's partial-reset merge keeps every entry of
    ``td`` (no world is redeployed, no step count or return is zeroed). A reset may still
    touch the env's and the transforms' own state (a pool refill check, generators): restore
    those *after* this reset.
    """

    def __init__(self) -> None:
        super().__init__()
        self._last: tuple[TensorDictBase, TensorDictBase] | None = None
        self._last_reset: TensorDictBase | None = None

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._last = (tensordict, next_tensordict)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._last_reset = tensordict_reset
        return tensordict_reset

    def next_input(self) -> TensorDictBase:
        """A copy of the tensordict the collector steps next (``[*B]``, no ``"collector"`` entry).

        Reads ``done`` once (a host sync). Raises ``RuntimeError`` before the first step.
        """
        if self._last is None:
            raise RuntimeError("NextInput.next_input(): the env has not stepped yet")
        env = self.parent
        root, nxt = self._last
        full = root.exclude("collector").set("next", nxt)  # set replaces the root's "next"
        # EnvBase._step_mdp's flags that differ from step_mdp's defaults (which keep every
        # other entry, done flags included, and drop the rewards): keep the action, and drop
        # the env's own reward keys
        out = step_mdp(full, exclude_action=False, reward_keys=env.reward_keys)
        done = nxt.get("done")
        if self._last_reset is not None and bool(done.any()):
            reset = self._last_reset.exclude(*env.reset_keys)
            if bool(done.all()):  # as torchrl.envs.utils._update_during_reset: a plain update
                out.update(reset)
            else:  # entries the reset does not write are zeroed in the reset rows (pad=0)
                out = out.where(~done.reshape(out.batch_size), other=reset, pad=0)
        return out.clone()

    @staticmethod
    def as_reset_input(tensordict: TensorDictBase) -> TensorDictBase:
        """``tensordict`` with an all-false ``"_reset"``: a reset that keeps every entry."""
        td = tensordict.clone(False)
        shape = (*td.batch_size, 1)
        return td.set("_reset", torch.zeros(shape, dtype=torch.bool, device=td.device))
