"""A fused ``torch.optim.Adam`` step without ``Adam.step``'s per-call bookkeeping."""
from __future__ import annotations

import torch


def _step_hooks(opt: torch.optim.Optimizer) -> bool:
    from torch.optim import optimizer as _optimizer

    return bool(opt._optimizer_step_pre_hooks or opt._optimizer_step_post_hooks
                or _optimizer._global_optimizer_pre_hooks or _optimizer._global_optimizer_post_hooks)


class _FusedAdamStep:
    """``opt.step()`` of a fused ``torch.optim.Adam``, minus its per-call Python bookkeeping.

    ``Adam.step`` spends ~0.25 ms per call re-collecting its state lists before the one
    ``torch._fused_adam_`` kernel does the arithmetic; for the paper's small networks that is
    as long as the arithmetic. The lists are collected once per burst (:meth:`refresh`) and
    the same kernel is called with the group's current hyper-parameters. ``opt.step()`` is
    used instead whenever it would do more: before the state exists, when step hooks are
    registered, when a gradient is missing.
    """

    def __init__(self, opt: torch.optim.Optimizer) -> None:
        self.opt = opt
        self.groups: list | None = None

    @staticmethod
    def supports(opt: torch.optim.Optimizer) -> bool:
        return type(opt) is torch.optim.Adam and all(
            g.get("fused") and not g.get("differentiable") and not g.get("decoupled_weight_decay")
            for g in opt.param_groups)

    def refresh(self) -> None:
        groups = []
        for g in self.opt.param_groups:
            # tensors that never get a gradient (e.g. action bounds listed with the actor's
            # parameters) are skipped by Adam.step and here alike
            params = [p for p in g["params"] if p.requires_grad]
            states = [self.opt.state.get(p) for p in params]
            if not all(states) or _step_hooks(self.opt):
                self.groups = None
                return
            devices = {(p.device, p.dtype) for p in params}
            if len(devices) != 1:
                self.groups = None
                return
            groups.append((g, params, [s["exp_avg"] for s in states],
                           [s["exp_avg_sq"] for s in states],
                           [s["max_exp_avg_sq"] for s in states] if g["amsgrad"] else [],
                           [s["step"] for s in states]))
        self.groups = groups

    def step(self) -> None:
        if self.groups is None:
            self.opt.step()
            return
        for g, params, exp_avgs, exp_avg_sqs, max_sqs, steps in self.groups:
            grads = [p.grad for p in params]
            if any(x is None for x in grads):
                self.opt.step()
                return
        for g, params, exp_avgs, exp_avg_sqs, max_sqs, steps in self.groups:
            beta1, beta2 = g["betas"]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(params, [p.grad for p in params], exp_avgs, exp_avg_sqs, max_sqs,
                               steps, amsgrad=g["amsgrad"], lr=g["lr"], beta1=beta1, beta2=beta2,
                               weight_decay=g["weight_decay"], eps=g["eps"], maximize=g["maximize"])

