"""A planner teacher in the collector: it flies a fixed share of the worlds while the learner explores.

:class:`TeacherMix` runs the collector's policy (actor and exploration) on every world of the
batch, then, while exploring (``ExplorationType.RANDOM``, as TorchRL's exploration modules
act), replaces the action of worlds ``[0, k)`` by a teacher's: a planner of
:mod:`uav_torchrl.planners`, which reads the true world state ``td["state"]``. It marks those
rows ``TEACHER_KEY``; their transitions go into the replay buffer with the others, so an
off-policy learner sees what the teacher does in the same kind of worlds (slowing down in a
dense field, going round a threat) next to what its own policy does, and may clone it
(``exploration.teacher_bc_weight``). The learnt actor reads only its observation, as without
a teacher. The same worlds are the teacher's for the whole learning stage, so every episode of
one world is flown by one hand; under ``DETERMINISTIC`` (the exploiting stage, evaluations) the
policy flies every world.
"""
from __future__ import annotations

import copy

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from uav_torchrl.envs.deploy import STATE_KEYS

__all__ = ["TeacherMix", "TEACHER_KEY", "teacher_worlds"]

#: the boolean entry ``[B]`` that marks the rows a teacher flew
TEACHER_KEY = "teacher"


def teacher_worlds(share: float, worlds: int) -> int:
    """The teacher-flown worlds of a batch of ``worlds``: ``round(share * worlds)``; ``share``
    must be in ``[0, 1)`` and leave at least one world to the learner."""
    if isinstance(share, bool) or not isinstance(share, (int, float)) or not 0.0 <= share < 1.0:
        raise ValueError(f"exploration.teacher_share={share!r}: expected a fraction in [0, 1)")
    k = int(round(share * worlds))
    if k >= worlds:
        raise ValueError(f"exploration.teacher_share={share!r}: the teacher would fly all "
                         f"{worlds} worlds (env.batch_size), the learner none")
    return k


class TeacherMix(TensorDictModuleBase):
    """``td -> td``: ``policy``'s action, with worlds ``[0, k)`` flown by ``teacher`` while exploring.

    Args:
        policy: the collector's policy (a TensorDict module writing ``"action"``).
        teacher: ``act(state) -> action [k, act_dim]`` on a dict of ``[k, ...]`` world-state
            tensors (:class:`~uav_torchrl.planners.MPPIPlanner`,
            :class:`~uav_torchrl.planners.SensedPlanner`); it sees the states of worlds
            ``[0, k)`` every exploring step, so it keeps each world's plan. A teacher with
            ``state_dict`` / ``load_state_dict`` is saved in this module's ``state_dict``
            (its extra state), so a checkpointed collector resumes the same plans.
        k: teacher-flown worlds, ``0 <= k <`` the batch's worlds.

    Writes ``"action"`` and ``TEACHER_KEY`` (``[B]`` bool, true for the teacher's rows).
    """

    def __init__(self, policy: TensorDictModuleBase, teacher, k: int) -> None:
        super().__init__()
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"teacher worlds k={k!r}: expected an integer >= 0")
        self.policy, self.teacher, self.k = policy, teacher, k
        self.in_keys = list(dict.fromkeys([*policy.in_keys, *(("state", s) for s in STATE_KEYS)]))
        self.out_keys = list(dict.fromkeys([*policy.out_keys, TEACHER_KEY]))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        b = tensordict.batch_size[0] if tensordict.batch_dims else 1
        flag = torch.zeros(tensordict.batch_size, dtype=torch.bool, device=tensordict.device)
        if self.k and exploration_type() in (ExplorationType.RANDOM, None):
            if self.k >= b:
                raise ValueError(f"TeacherMix: k={self.k} teacher worlds, but the batch holds "
                                 f"{b}: no world would be the learner's")
            state = tensordict.get("state")
            with torch.no_grad():
                own = self.teacher.act({key: state.get(key)[: self.k] for key in STATE_KEYS})
            action = tensordict.get("action").clone()
            action[: self.k] = own.to(action)
            tensordict.set("action", action)
            flag[: self.k] = True
        return tensordict.set(TEACHER_KEY, flag)

    # the teacher's plans travel with the collector's checkpoint (nn.Module extra state)
    def get_extra_state(self) -> dict:
        save = getattr(self.teacher, "state_dict", None)
        return {} if save is None else copy.deepcopy(save())

    def set_extra_state(self, state: dict) -> None:
        load = getattr(self.teacher, "load_state_dict", None)
        if state and load is not None:
            load(state)
