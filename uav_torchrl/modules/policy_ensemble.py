"""Several policies of one architecture flown as one: every member acts on the observation, the
action is their per-dimension median (or mean).

Independently learnt policies of one recipe fail in different worlds, so a vote among them
avoids some of each member's mistakes. The median is the default because two members that
dodge a threat on opposite sides have a mean that flies into it; the median follows the
majority. The members' weights are stacked into one :class:`~tensordict.TensorDict` and
called at once with ``torch.vmap``, so ``K`` members cost one batched call, not ``K`` module
calls.
"""
from __future__ import annotations

import copy
from typing import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from uav_torchrl.modules.ensemble_call import ensemble_call

__all__ = ["PolicyEnsemble", "ENSEMBLE_COMBINES"]

#: How the members' actions become one: ``median`` (per dimension; the mean of the two middle
#: values for an even count) or ``mean``.
ENSEMBLE_COMBINES = ("median", "mean")


class PolicyEnsemble(TensorDictModuleBase):
    """``observation -> action`` by ``combine`` over the actions of ``members``.

    ``members``: at least two policies (``td -> td`` modules writing ``action_key`` from
    ``in_keys``) with the same architecture, so their parameters stack. The ensemble's
    ``state_dict`` is the stacked parameters (a leading dimension of ``len(members)``).
    Under ``DETERMINISTIC`` stochastic members (SAC's actor) each take their mode; under
    ``ExplorationType.RANDOM`` they share one noise draw (``vmap(randomness="same")``: the
    distributions sample in place, which vmap cannot draw apart), so members differ by
    their location and scale only. Actions inside a box stay inside it: the median and the
    mean of points in a box lie in it.
    """

    def __init__(self, members: Sequence[TensorDictModuleBase], combine: str = "median",
                 action_key: str = "action") -> None:
        if combine not in ENSEMBLE_COMBINES:
            raise ValueError(f"ensemble combine={combine!r}: expected one of {list(ENSEMBLE_COMBINES)}")
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 members, got {len(members)}")
        super().__init__()
        self.params = TensorDict.from_modules(*members, as_module=True)
        # The members' architecture without weights, lent each member's slice in turn; kept
        # out of the module tree so the state_dict holds only the stacked weights.
        self.__dict__["_call"] = ensemble_call(copy.deepcopy(members[0]).to("meta"), randomness="same")
        self.combine = combine
        self.action_key = action_key
        self.in_keys = list(members[0].in_keys)
        self.out_keys = [action_key]

    @property
    def members(self) -> int:
        """How many policies vote."""
        return self.params.batch_size[0]

    def member_actions(self, td: TensorDictBase) -> torch.Tensor:
        """Every member's action for ``td``: ``[members, *td.batch_size, act_dim]``."""
        return self._call(td.select(*self.in_keys), self.params)[self.action_key]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        actions = self.member_actions(td)
        if self.combine == "median":
            td[self.action_key] = torch.quantile(actions, 0.5, dim=0)
        else:
            td[self.action_key] = actions.mean(0)
        return td
