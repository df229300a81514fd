"""`Update`'s own mechanics on stand-in objectives: the checks, the optimiser names, the target
update schedule, TD3's policy delay, gradient clipping, the mini-batch sources, the burst means,
the state round trip, and the fused-Adam fast path against `torch.optim.Adam` itself.

The objectives here are two-parameter quadratics with hand-known gradients, so every expected
value below is worked out from the docstrings, not read from the code. The equality of the
tensor-level objectives with TorchRL's losses is `test_update.py`.
"""
from __future__ import annotations

import logging
import re
import warnings

import pytest
import torch
from _messages import exact
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictParams, TensorDictSequential
from torch.optim import optimizer as optimizer_module
from torchrl.data import Bounded
from torchrl.modules import MLP, TanhModule, ValueOperator
from torchrl.objectives import DDPGLoss, HardUpdate, LossModule, SoftUpdate, TD3Loss, ValueEstimators

import uav_torchrl.trainers.fused_adam as fused_adam_module
import uav_torchrl.trainers.objectives as objectives_module
import uav_torchrl.trainers.update as update_module
from tests.test_update import transitions
from uav_torchrl.modules.tensor_net import _Unsupported
from uav_torchrl.trainers import DDPGObjective, LossModuleObjective, TransitionReplay, Update
from uav_torchrl.trainers.fused_adam import _FusedAdamStep


class Quadratic:
    """``loss_value = |c - x|^2`` and, on policy updates, ``loss_actor = |a - x|^2``, with ``x`` the
    mean of the batch's ``"x"`` and ``a``, ``c`` two ``[2]`` parameters starting at 0; also
    reports ``x_mean``. Records every call's ``(policy, batch)``."""

    def __init__(self, **attrs) -> None:
        self.actor = torch.nn.Parameter(torch.zeros(2))
        self.critic = torch.nn.Parameter(torch.zeros(2))
        self.calls: list[tuple[bool, object]] = []
        self.returned: list[dict[str, torch.Tensor]] = []
        self.__dict__.update(attrs)

    def __call__(self, batch, policy: bool = True):
        self.calls.append((policy, batch))
        x = batch["x"].float().mean()
        loss_value = ((self.critic - x) ** 2).sum()
        out = {"loss_value": loss_value.detach(), "x_mean": x.detach()}
        total = loss_value
        if policy:
            loss_actor = ((self.actor - x) ** 2).sum()
            out["loss_actor"] = loss_actor.detach()
            total = total + loss_actor
        self.returned.append(out)
        return total, out


class Numbered:
    """A TorchRL-style buffer: ``sample(n)`` returns the next ``n`` numbers as ``"x"``; records
    the arguments of each call."""

    def __init__(self, constant: float | None = None) -> None:
        self.asked: list[tuple] = []
        self.next = 0
        self.constant = constant

    def __len__(self) -> int:
        return 1000

    def sample(self, *args):
        self.asked.append(args)
        n = args[0] if args else 3
        if self.constant is not None:
            x = torch.full((n,), self.constant)
        else:
            x = torch.arange(self.next, self.next + n, dtype=torch.float32)
            self.next += n
        return TensorDict({"x": x}, [n])


class _Vector(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.v = torch.nn.Parameter(torch.zeros(2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.v


class Targeted(LossModule):
    """A TorchRL loss holding a ``[2]`` critic ``c`` (``.critic``) and its target copy
    (``.target``), for ``SoftUpdate``: a :class:`Quadratic` trains ``c`` through
    ``Quadratic(critic=loss.critic)``."""

    critic_network: TensorDictModule
    critic_network_params: TensorDictParams
    target_critic_network_params: TensorDictParams

    def __init__(self) -> None:
        super().__init__()
        self.convert_to_functional(TensorDictModule(_Vector(), ["x"], ["y"]), "critic_network",
                                   create_target_params=True)

    @property
    def critic(self) -> torch.nn.Parameter:
        return self.critic_network_params["module", "v"]

    @property
    def target(self) -> torch.Tensor:
        return self.target_critic_network_params["module", "v"]

    def forward(self, td):  # pragma: no cover - the objective is the Quadratic
        raise NotImplementedError


def sgd(obj: Quadratic, lr: float = 0.1) -> dict[str, torch.optim.Optimizer]:
    return {"actor": torch.optim.SGD([obj.actor], lr=lr), "critic": torch.optim.SGD([obj.critic], lr=lr)}


def make(obj: Quadratic | None = None, optimizers=None, source=None, **kw) -> Update:
    obj = obj if obj is not None else Quadratic()
    kw.setdefault("batch_size", 4)
    return Update(obj, optimizers if optimizers is not None else sgd(obj),
                  source=source if source is not None else Numbered(), **kw)


# ---------------------------------------------------------------- checks and names
@pytest.mark.parametrize("kwargs, message", [
    ({"batch_size": 0}, "batch_size must be >= 1 or None, got 0"),
    ({"batch_size": True}, "batch_size must be >= 1 or None, got True"),
    ({"target_update_interval": 0}, "target_update_interval must be >= 1, got 0"),
    ({"target_update_interval": True}, "target_update_interval must be >= 1, got True"),
    ({"tau": 0.0}, "tau must be in (0, 1], got 0.0"),
    ({"tau": 1.5}, "tau must be in (0, 1], got 1.5"),
    ({"policy_delay": 0}, "policy_delay must be an integer >= 1, got 0"),
    ({"policy_delay": 1.5}, "policy_delay must be an integer >= 1, got 1.5"),
    ({"policy_delay": True}, "policy_delay must be an integer >= 1, got True"),
    ({"clip_grad_norm": 0.0}, "clip_grad_norm must be > 0 or None, got 0.0"),
    ({"clip_grad_norm": -1.0}, "clip_grad_norm must be > 0 or None, got -1.0"),
])
def test_bad_settings_are_refused_naming_the_value(kwargs, message):
    with pytest.raises(ValueError, match=exact(message)):
        make(**kwargs)


def test_settings_at_their_bounds_are_accepted():
    loss = Targeted()
    obj = Quadratic(critic=loss.critic)
    u = make(obj, batch_size=1, tau=1.0, loss=loss, clip_grad_norm=0.5, target_update_interval=1, policy_delay=1)
    assert (u.batch_size, u.tau, u.clip_grad_norm, u.policy_delay) == (1, 1.0, 0.5, 1)
    assert make(batch_size=None).batch_size is None


def test_optimizers_are_named_by_mapping_key_or_position():
    obj = Quadratic()
    a, c = torch.optim.SGD([obj.actor], lr=0.1), torch.optim.SGD([obj.critic], lr=0.1)
    assert list(make(obj, a).optimizers) == ["0"]
    assert list(make(obj, [a, c]).optimizers) == ["0", "1"]
    assert make(obj, {"pi": a, "q": c}).optimizers == {"pi": a, "q": c}
    assert make(obj, [a, c]).params == [obj.actor, obj.critic]
    with pytest.raises(ValueError, match=r"^optimizers must be one or more torch optimizers, got \[\]$"):
        make(obj, [])
    with pytest.raises(ValueError, match=r"one or more torch optimizers, got \{'pi': 'adam'\}"):
        make(obj, {"pi": "adam"})


# ---------------------------------------------------------------- target networks
def test_soft_update_follows_every_kth_update():
    """theta' <- theta' + tau (theta - theta') after updates K, 2K, ... only."""
    loss = Targeted()
    obj = Quadratic(critic=loss.critic)
    u = make(obj, source=Numbered(constant=3.0), tau=0.25, loss=loss, target_update_interval=2)
    assert isinstance(u.target_updater, SoftUpdate) and u.target_updater.eps == pytest.approx(0.75)
    with torch.no_grad():
        loss.target.fill_(4.0)
    target = loss.target
    want = target.clone()
    for n in range(1, 6):
        u.run(1)
        if n % 2 == 0:
            want = want + 0.25 * (obj.critic.detach() - want)
        torch.testing.assert_close(target, want, rtol=0, atol=1e-7)
        assert u.target_updates == n // 2
        assert u.updates_done == n


def test_without_tau_or_updater_no_target_moves():
    u = make(source=Numbered(constant=3.0))
    u.run(3)
    assert (u.target_updates, u.target_updater) == (0, None)


def test_a_soft_update_needs_a_torchrl_loss_with_targets():
    with pytest.raises(ValueError, match="^a soft update \\(tau\\) needs the loss module$"):
        make(tau=0.1)
    with pytest.raises(ValueError, match="^The loss_module must be a LossModule instance.$"):
        make(tau=0.1, loss=torch.nn.Module())
    net = _ddpg_loss()
    loss = DDPGLoss(net.actor_network, net.value_network, delay_actor=False, delay_value=False)
    with pytest.raises(RuntimeError, match="^Did not find any target parameters or buffers in the loss module.$"):
        make(tau=0.1, loss=loss)


class CountingUpdater:
    """Stands in for a TorchRL ``TargetNetUpdater`` (e.g. ``HardUpdate``)."""

    def __init__(self) -> None:
        self.steps = 0
        self.loaded = None

    def step(self) -> None:
        self.steps += 1

    def state_dict(self):
        return {"steps": self.steps}

    def load_state_dict(self, state) -> None:
        self.loaded = dict(state)


def test_a_target_updater_is_stepped_every_kth_update_and_checkpointed():
    updater = CountingUpdater()
    u = make(source=Numbered(constant=1.0), target_updater=updater, target_update_interval=3)
    u.run(7)
    assert (updater.steps, u.target_updates) == (2, 2)
    state = u.state_dict()
    assert state["target_updater"] == {"steps": 2}
    fresh = CountingUpdater()
    v = make(target_updater=fresh, target_update_interval=3)
    v.load_state_dict(state)
    assert fresh.loaded == {"steps": 2}
    assert (v.updates_done, v.target_updates) == (7, 2)


# ---------------------------------------------------------------- one update
@pytest.mark.parametrize("delay", [2, 3])
def test_policy_delay_steps_the_policy_optimizers_on_every_dth_update_only(delay):
    obj = Quadratic()
    u = make(obj, source=Numbered(constant=3.0), policy_delay=delay)
    for n in range(1, 2 * delay + 1):
        actor, critic = obj.actor.detach().clone(), obj.critic.detach().clone()
        u.run(1)
        policy = n % delay == 0
        assert obj.calls[-1][0] is policy
        assert bool((obj.actor != actor).all()) is policy, n
        assert bool((obj.critic != critic).all()), n


def test_optimizers_not_named_as_policy_optimizers_step_every_update():
    obj = Quadratic()
    u = make(obj, source=Numbered(constant=3.0), policy_delay=2, policy_optimizers=("critic",))
    # "critic" is now the delayed one; "actor" steps whenever its loss has a gradient
    u.run(1)
    assert bool((obj.critic == 0).all()) and obj.calls[-1][0] is False
    u.run(1)
    assert bool((obj.critic != 0).all())


def test_with_no_policy_delay_every_update_steps_everything():
    obj = Quadratic()
    u = make(obj, source=Numbered(constant=3.0))
    for _ in range(3):
        actor = obj.actor.detach().clone()
        u.run(1)
        assert obj.calls[-1][0] is True
        assert bool((obj.actor != actor).all())


def test_gradients_are_clipped_to_the_global_norm():
    """With x = 3 and both parameters at 0 the gradient is -6 per entry, global norm 12; SGD with
    lr 1 moves each entry by the clipped gradient: 6 unclipped, 6 * 1.5 / 12 = 0.75 clipped."""
    for clip, step in ((None, 6.0), (1.5, 0.75)):
        obj = Quadratic()
        make(obj, sgd(obj, lr=1.0), source=Numbered(constant=3.0), clip_grad_norm=clip).run(1)
        torch.testing.assert_close(torch.cat([obj.actor.detach(), obj.critic.detach()]),
                                   torch.full((4,), step), rtol=1e-5, atol=0)


def test_gradients_are_cleared_before_a_burst_and_after_each_update():
    clean, dirty = Quadratic(), Quadratic()
    dirty.critic.grad = torch.full((2,), 100.0)  # left over from elsewhere
    for obj in (clean, dirty):
        make(obj, source=Numbered(constant=3.0)).run(2)
        assert obj.actor.grad is None and obj.critic.grad is None
    torch.testing.assert_close(dirty.critic.detach(), clean.critic.detach(), rtol=0, atol=0)


def test_run_returns_each_values_mean_over_the_updates_that_computed_it():
    obj = Quadratic()
    u = make(obj, source=Numbered(), policy_delay=2)
    out = u.run(4)  # batches 0..3, 4..7, 8..11, 12..15: means 1.5, 5.5, 9.5, 13.5
    assert float(out["x_mean"]) == pytest.approx(7.5, rel=1e-6)
    actor = [r["loss_actor"] for r in obj.returned if "loss_actor" in r]
    assert len(actor) == 2
    assert float(out["loss_actor"]) == pytest.approx(float(sum(actor) / 2), rel=1e-6)
    value = [r["loss_value"] for r in obj.returned]
    assert float(out["loss_value"]) == pytest.approx(float(sum(value) / 4), rel=1e-6)
    assert set(out) == {"x_mean", "loss_value", "loss_actor"}
    assert Update.__call__ is Update.run


# ---------------------------------------------------------------- mini-batches
def test_batches_from_a_torchrl_style_buffer():
    src = Numbered()
    make(source=src, batch_size=4).run(2)
    assert src.asked == [(4,), (4,)]
    src = Numbered()
    make(source=src, batch_size=None).run(2)
    assert src.asked == [(), ()]


def test_batches_from_a_torchrl_style_buffer_are_moved_to_the_device():
    class Where(Quadratic):
        def __call__(self, batch, policy=True):
            self.calls.append((policy, batch.device))
            return (self.critic ** 2).sum() + (self.actor ** 2).sum(), {}

    obj = Where()
    make(obj, device="meta").run(1)
    assert obj.calls[-1][1] == torch.device("meta")
    obj = Where()
    make(obj).run(1)
    assert obj.calls[-1][1] is None


def _replay(n: int = 10) -> TransitionReplay:
    rb = TransitionReplay(50)
    rb.extend(TensorDict({"x": torch.arange(n, dtype=torch.float32),
                          "y": torch.arange(n, dtype=torch.float32) * 10}, [n]))
    return rb


def test_batches_from_a_transition_replay_are_the_selected_keys_as_tensors():
    rb = _replay()
    seen = []
    obj = Quadratic(wants_tensordict=False, select_keys=lambda keys: seen.append(list(keys)) or ["x"])
    make(obj, source=rb, batch_size=5).run(3)
    assert seen == [["x", "y"]]
    for _, batch in obj.calls:
        assert type(batch) is dict and list(batch) == ["x"] and batch["x"].shape == (5,)


def test_batches_from_a_transition_replay_as_tensordicts_when_wanted():
    obj = Quadratic()  # no wants_tensordict attribute: TensorDicts, every stored key
    make(obj, source=_replay(), batch_size=5).run(2)
    for _, batch in obj.calls:
        assert isinstance(batch, TensorDict) and batch.batch_size == torch.Size([5])
        assert set(batch.keys()) == {"x", "y"}
        torch.testing.assert_close(batch["y"], batch["x"] * 10)  # whole rows


# ---------------------------------------------------------------- state
def _adam_update(obj: Quadratic, **kw) -> Update:
    opts = {"actor": torch.optim.Adam([obj.actor], lr=0.1), "critic": torch.optim.Adam([obj.critic], lr=0.1)}
    return make(obj, opts, source=Numbered(), **kw)


def test_state_round_trip_restores_counters_and_optimizers():
    loss = Targeted()
    u = _adam_update(Quadratic(critic=loss.critic), tau=0.5, loss=loss)
    u.run(3)
    state = u.state_dict()
    assert set(state) == {"updates_done", "target_updates", "optimizers", "target_updater"}
    assert state["target_updater"] == {"initialized": True}  # SoftUpdate's own state
    assert set(u.state_dict(optimizers=False)) == {"updates_done", "target_updates"}
    b = Quadratic()
    v = _adam_update(b)
    v.load_state_dict(state)
    assert (v.updates_done, v.target_updates) == (3, 3)
    for name in ("actor", "critic"):
        got, want = v.optimizers[name].state_dict()["state"][0], u.optimizers[name].state_dict()["state"][0]
        torch.testing.assert_close(got, want, rtol=0, atol=0)


def test_a_legacy_state_lists_the_optimizers_in_order():
    a = Quadratic()
    u = _adam_update(a)
    u.run(2)
    state = u.state_dict()
    state["optimizers"] = [state["optimizers"]["actor"], state["optimizers"]["critic"]]
    v = _adam_update(Quadratic())
    v.load_state_dict(state)
    torch.testing.assert_close(v.optimizers["critic"].state_dict()["state"][0]["exp_avg"],
                               u.optimizers["critic"].state_dict()["state"][0]["exp_avg"])


def test_a_state_of_other_optimizers_is_refused_naming_both():
    u = _adam_update(Quadratic())
    state = u.state_dict()
    del state["optimizers"]["critic"]
    with pytest.raises(ValueError, match=re.escape(
            "the state holds optimizers ['actor'], this update has ['actor', 'critic']")):
        _adam_update(Quadratic()).load_state_dict(state)


# ---------------------------------------------------------------- with a TorchRL loss
def _ddpg_loss() -> DDPGLoss:
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, (2,))
    actor = TensorDictSequential(
        TensorDictModule(MLP(in_features=3, out_features=2, num_cells=[8]), ["observation"], ["logits"]),
        TanhModule(["logits"], ["action"], spec=spec))
    critic = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[8]), ["observation", "action"])
    return DDPGLoss(actor, critic, delay_actor=True, delay_value=True)


def _loss_opts(loss):
    return {"actor": torch.optim.SGD(loss.actor_network_params.values(True, True), lr=0.1),
            "critic": torch.optim.SGD(loss.value_network_params.values(True, True), lr=0.1)}


def _warns_of_no_updater(loss: LossModule) -> bool:
    """Whether reading the loss's target parameters warns that no target updater owns them."""
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        loss.target_value_network_params  # noqa: B018 - the read is what may warn
    return any(str(w.message) == loss.TARGET_NET_WARNING for w in seen)


def test_a_soft_update_from_the_loss_is_torchrls_soft_update_of_it():
    loss = _ddpg_loss()
    assert _warns_of_no_updater(loss)
    u = Update(objectives_module.make_objective(loss), _loss_opts(loss), source=Numbered(), tau=0.1,
               loss=loss)
    assert not _warns_of_no_updater(loss)
    assert isinstance(u.target_updater, SoftUpdate) and u.target_updater.loss_module is loss
    assert u.target_updater.eps == pytest.approx(0.9)


def test_for_loss_builds_the_soft_update_before_the_objective_reads_the_targets():
    loss = _ddpg_loss()
    u = Update.for_loss(loss, _loss_opts(loss), source=Numbered())
    assert u.target_updater is None and _warns_of_no_updater(loss)  # no tau: nothing updates them
    loss = _ddpg_loss()
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=re.escape(loss.TARGET_NET_WARNING))
        u = Update.for_loss(loss, _loss_opts(loss), source=Numbered(), tau=0.1,
                            actor_logit_penalty=0.2)
    assert u.objective.logit_penalty == pytest.approx(0.2)
    assert isinstance(u.target_updater, SoftUpdate) and u.target_updater.loss_module is loss
    hard = HardUpdate(loss, value_network_update_interval=1)
    assert Update.for_loss(loss, _loss_opts(loss), source=Numbered(), tau=0.1,
                           target_updater=hard).target_updater is hard


def test_a_tau_over_one_half_is_taken_as_tau_without_torchrls_eps_note():
    loss = Targeted()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u = make(Quadratic(critic=loss.critic), tau=0.75, loss=loss)
    assert u.target_updater.eps == pytest.approx(0.25)


def test_compile_asks_the_compiler_about_the_parameters_device(monkeypatch):
    seen = []
    monkeypatch.setattr(update_module, "_compiler_works", lambda device: seen.append(device) or True)
    compiled = []
    obj = Quadratic(compile=lambda: compiled.append(True))
    meta = torch.nn.Parameter(torch.zeros(2, device="meta"))
    opt = torch.optim.SGD([obj.critic, meta], lr=0.1)  # the first parameter's device decides
    make(obj, opt)
    assert (seen, compiled) == ([], [])  # compile is off by default
    make(obj, opt, compile=True, device="meta")
    assert seen == [torch.device("cpu")] and compiled == [True]
    monkeypatch.setattr(update_module, "_compiler_works", lambda device: False)
    make(obj, opt, compile=True)
    assert compiled == [True]


# ---------------------------------------------------------------- fused Adam
def _params(seed: int, dtype=torch.float32) -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(seed)
    return [torch.nn.Parameter(torch.randn(5, generator=g, dtype=dtype)),
            torch.nn.Parameter(torch.randn(3, 2, generator=g, dtype=dtype))]


def test_fused_adam_step_supports_only_plain_fused_adam():
    p = _params(0)
    assert _FusedAdamStep.supports(torch.optim.Adam(p, fused=True))
    assert not _FusedAdamStep.supports(torch.optim.Adam(p))
    assert not _FusedAdamStep.supports(torch.optim.AdamW(p, fused=True))
    assert not _FusedAdamStep.supports(torch.optim.Adam(p, fused=True, decoupled_weight_decay=True))
    two = torch.optim.Adam([{"params": p[:1]}, {"params": p[1:], "fused": False}], fused=True)
    assert not _FusedAdamStep.supports(two)
    diff = torch.optim.Adam(p, fused=True)
    diff.param_groups[0]["differentiable"] = True
    assert not _FusedAdamStep.supports(diff)


def _grads(params, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    for p in params:
        p.grad = torch.randn(p.shape, generator=g, dtype=p.dtype)


@pytest.mark.parametrize("kw", [{}, {"amsgrad": True}, {"weight_decay": 0.1, "maximize": True}])
def test_fused_adam_step_is_bitwise_adam_step(kw):
    ref, fast = _params(1), _params(1)
    opt_ref = torch.optim.Adam(ref, lr=0.01, fused=True, **kw)
    opt_fast = torch.optim.Adam(fast, lr=0.01, fused=True, **kw)
    stepper = _FusedAdamStep(opt_fast)
    for i in range(4):
        _grads(ref, i)
        _grads(fast, i)
        opt_ref.step()
        if i == 1:
            stepper.refresh()  # the state exists from the first step on
            assert stepper.groups is not None
            calls = []
            opt_fast.step = lambda *a, **k: calls.append(1)  # must not be used from here on
        stepper.step()
        for a, b in zip(ref, fast):
            torch.testing.assert_close(b, a, rtol=0, atol=0)
    assert calls == []


def test_fused_adam_step_falls_back_to_adam_step():
    # before the optimiser has state: refresh leaves it to opt.step (which creates the state)
    ref, fast = _params(2), _params(2)
    opt_ref, opt_fast = torch.optim.Adam(ref, fused=True), torch.optim.Adam(fast, fused=True)
    stepper = _FusedAdamStep(opt_fast)
    assert stepper.groups is None
    stepper.refresh()
    assert stepper.groups is None
    _grads(ref, 0)
    _grads(fast, 0)
    opt_ref.step()
    stepper.step()
    for a, b in zip(ref, fast):
        torch.testing.assert_close(b, a, rtol=0, atol=0)
    # a missing gradient: opt.step, which leaves that parameter alone
    stepper.refresh()
    _grads(ref, 1)
    _grads(fast, 1)
    ref[0].grad = fast[0].grad = None
    before = fast[0].detach().clone()
    opt_ref.step()
    stepper.step()
    torch.testing.assert_close(fast[0], before, rtol=0, atol=0)
    torch.testing.assert_close(fast[1], ref[1], rtol=0, atol=0)
    # step hooks registered: opt.step, so that they run
    hooked = []
    opt_fast.register_step_post_hook(lambda *a: hooked.append(1))
    stepper.refresh()
    assert stepper.groups is None
    _grads(fast, 2)
    stepper.step()
    assert hooked == [1]


def test_fused_adam_step_skips_tensors_without_gradients_and_mixed_dtypes():
    p = _params(3)
    frozen = torch.zeros(4)  # listed but never trained (e.g. action bounds)
    opt = torch.optim.Adam(p + [frozen], fused=True)
    _grads(p, 0)
    opt.step()
    stepper = _FusedAdamStep(opt)
    stepper.refresh()
    assert stepper.groups is not None and len(stepper.groups[0][1]) == 2
    # float32 and float64 in one group: one fused call cannot take both
    mixed = [torch.nn.Parameter(torch.ones(3)), torch.nn.Parameter(torch.ones(3, dtype=torch.float64))]
    opt = torch.optim.Adam(mixed, lr=0.5, fused=True)
    _grads(mixed, 0)
    opt.step()
    stepper = _FusedAdamStep(opt)
    stepper.refresh()
    assert stepper.groups is None
    before = [m.detach().clone() for m in mixed]
    _grads(mixed, 1)
    stepper.step()
    assert all(bool((m != b).all()) for m, b in zip(mixed, before))


# ---------------------------------------------------------------- objectives' own checks
def _batch(n: int = 6, terminated: bool = True) -> TensorDict:
    """``transitions`` of the 3-observation loss, with ``terminated`` equal to ``done`` (kept or
    left out)."""
    td = transitions(n, seed=n, obs_dim=3)
    td["next", "terminated"] = td["next", "done"].clone()
    return td if terminated else td.exclude(("next", "terminated"))


def test_a_tensor_objective_refuses_what_it_cannot_fuse_naming_it():
    def refused(loss, message):
        with pytest.raises(_Unsupported, match=exact(message)):
            DDPGObjective(loss)

    loss = _ddpg_loss()
    loss.reduction = "sum"
    refused(loss, "reduction='sum'")
    loss = _ddpg_loss()
    loss.loss_function = "cosine"
    refused(loss, "loss_function 'cosine'")
    loss = _ddpg_loss()
    loss.make_value_estimator(ValueEstimators.TDLambda)
    refused(loss, "value estimator TDLambdaEstimator (only plain TD(0) is fused)")
    loss = _ddpg_loss()
    loss.value_estimator.average_rewards = True
    refused(loss, "value estimator TD0Estimator (only plain TD(0) is fused)")
    two = TensorDictModule(lambda o, g: o[..., :2], ["observation", "goal"], ["action"])
    refused(DDPGLoss(two, _ddpg_loss().value_network, delay_actor=True, delay_value=True),
            "actor in_keys ['observation', 'goal']")
    swapped = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[8]), ["action", "observation"])
    refused(DDPGLoss(_ddpg_loss().actor_network, swapped, delay_actor=True, delay_value=True),
            "critic in_keys ['action', 'observation']")


def test_an_l1_critic_loss_is_fused_as_l1():
    loss = _ddpg_loss()
    loss.loss_function = "l1"
    batch = _batch()
    _, fast = DDPGObjective(loss)(batch)
    stock = loss(batch.clone())
    assert float(fast["loss_value"]) == pytest.approx(float(stock["loss_value"]), rel=1e-5)


def test_without_terminated_the_objective_reads_done():
    obj = DDPGObjective(_ddpg_loss())
    stored = ["observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done")]
    assert obj.select_keys(stored)[-1] == ("next", "done")
    assert obj.select_keys(stored + [("next", "terminated")])[-1] == ("next", "terminated")
    with pytest.raises(KeyError, match=re.escape(
            "the replay stores ['observation', 'action'], the objective needs "
            "[('next', 'observation'), ('next', 'reward'), ('next', 'done')]")):
        obj.select_keys(["observation", "action"])
    with_term, without = _batch(terminated=True), _batch(terminated=False)
    a, b = obj(with_term)[1]["loss_value"], obj(without)[1]["loss_value"]
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_compile_puts_the_whole_loss_under_one_static_graph(monkeypatch):
    seen = {}
    monkeypatch.setattr(objectives_module.torch, "compile", lambda fn, **kw: seen.update(kw, fn=fn) or fn)
    obj = objectives_module.make_objective(_ddpg_loss())
    obj.compile()
    assert seen == {"fn": obj._loss, "fullgraph": True, "dynamic": False} and obj.compiled


def test_a_failing_compile_warns_once_with_the_first_line_and_runs_eagerly(monkeypatch, caplog):
    long = "x" * 300

    def broken(fn, **kw):
        def call(*args):
            raise RuntimeError(f"{long}\nsecond line")
        return call

    monkeypatch.setattr(objectives_module.torch, "compile", broken)
    obj = objectives_module.make_objective(_ddpg_loss())
    obj.compile()
    batch = _batch()
    with caplog.at_level(logging.WARNING, logger=objectives_module.__name__):
        total, out = obj(batch)
        obj(batch)
    assert caplog.messages == [f"Update: torch.compile of the DDPGObjective failed (RuntimeError: "
                               f"{long[:200]}); running eagerly"]
    assert obj.compiled is False and "_compiled_loss" not in obj.__dict__
    want, _ = objectives_module.make_objective(_ddpg_loss())(batch)
    torch.testing.assert_close(total, want, rtol=0, atol=0)


class _Parts(torch.nn.Module):
    """A custom loss module: two loss terms and an entry that is not a loss."""

    def __init__(self, names=("loss_actor", "loss_value")) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(()))
        self.names = names

    def forward(self, td):
        out = {"other": self.w * 0}
        out.update({name: self.w * (i + 2) for i, name in enumerate(self.names)})
        return TensorDict(out, [])


def test_a_generic_objective_sums_the_loss_entries_and_leaves_the_policy_ones_out():
    obj = LossModuleObjective(_Parts())
    assert obj.metric_names == ()
    total, out = obj(TensorDict({}, []))  # policy update by default
    assert float(total) == 5.0 and set(out) == {"loss_actor", "loss_value"}
    assert obj.metric_names == ("loss_actor", "loss_value")
    total, out = obj(TensorDict({}, []), False)
    assert float(total) == 3.0 and set(out) == {"loss_value"}
    total, out = LossModuleObjective(_Parts(), policy_loss_keys=("loss_value",))(TensorDict({}, []), False)
    assert float(total) == 2.0 and set(out) == {"loss_actor"}
    with pytest.raises(RuntimeError, match=re.escape("the loss module returned no 'loss*' entry: ['other']")):
        LossModuleObjective(_Parts(names=()))(TensorDict({}, []))


def test_a_generic_objective_computes_only_the_critic_of_ddpg_and_td3_off_policy_updates():
    ddpg = _ddpg_loss()
    batch = _batch()
    total, out = LossModuleObjective(ddpg)(batch.clone(), False)
    assert set(out) == {"loss_value"}
    torch.testing.assert_close(total, ddpg.loss_value(batch.clone())[0])
    torch.manual_seed(1)
    spec = Bounded(-1.0, 1.0, (2,))
    td3 = TD3Loss(ddpg.actor_network, ddpg.value_network, action_spec=spec)
    torch.manual_seed(2)
    total, out = LossModuleObjective(td3)(batch.clone(), False)
    assert set(out) == {"loss_qvalue"}
    torch.manual_seed(2)
    torch.testing.assert_close(total, td3.value_loss(batch.clone())[0])


def test_the_default_mini_batch_is_256():
    assert Update(Quadratic(), sgd(Quadratic()), source=Numbered()).batch_size == 256


def test_a_ddpg_critic_only_call_computes_the_critic_loss_alone():
    total, out = DDPGObjective(_ddpg_loss())(_batch(), False)
    assert set(out) == {"loss_value"} and torch.equal(total.detach(), out["loss_value"])


def test_an_actor_that_does_not_write_the_losss_action_is_refused():
    loss = _ddpg_loss()
    other = TensorDictSequential(loss.actor_network.module[0],
                                 TanhModule(["logits"], ["act"], spec=Bounded(-1.0, 1.0, (2,))))
    with pytest.raises(_Unsupported, match=re.escape("actor out_keys ['logits', 'act'] lack 'action'")):
        DDPGObjective(DDPGLoss(other, loss.value_network, delay_actor=True, delay_value=True))


def test_the_logit_penalty_needs_one_tanh_module_and_a_fused_objective():
    critic = _ddpg_loss().value_network
    plain = TensorDictModule(MLP(in_features=3, out_features=2, num_cells=[8]), ["observation"], ["action"])
    with pytest.raises(ValueError, match=re.escape(
            "actor_logit_penalty=0.1 needs an actor squashed by one TanhModule, got TensorDictModule")):
        objectives_module.make_objective(DDPGLoss(plain, critic, delay_actor=True, delay_value=True),
                                     actor_logit_penalty=0.1)
    with pytest.raises(ValueError, match=re.escape(
            "actor_logit_penalty=0.1 is supported by the DDPG / TD3 objectives only, not _Parts")):
        objectives_module.make_objective(_Parts(), actor_logit_penalty=0.1)


def test_a_global_optimiser_hook_of_either_kind_sends_fused_adam_to_opt_step():
    opt = torch.optim.Adam(_params(5), fused=True)
    assert not fused_adam_module._step_hooks(opt)
    for register in (optimizer_module.register_optimizer_step_pre_hook,
                     optimizer_module.register_optimizer_step_post_hook):
        handle = register(lambda *a, **k: None)
        try:
            assert fused_adam_module._step_hooks(opt)
        finally:
            handle.remove()


def test_a_target_updater_without_state_and_a_state_without_updater_state():
    class Stateless:
        def step(self) -> None:
            pass

    u = make(target_updater=Stateless())
    u.run(1)
    assert "target_updater" not in u.state_dict()
    v = make(target_updater=CountingUpdater())
    v.load_state_dict(u.state_dict())  # nothing saved for it: the updater is left as it is
    assert v.target_updater.loaded is None and v.updates_done == 1
    w = make()
    w.load_state_dict({"updates_done": 2, "target_updates": 0, "target_updater": {"steps": 1}})
    assert w.updates_done == 2


def _td3_loss(action_key="action", obs_key="observation", noise: float = 0.2) -> TD3Loss:
    """TD3 on a 3-observation, 2-action task in [-1, 1]^2, with the smoothing noise ``noise``
    (clipped at the same value), its action read from ``action_key``."""
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, (2,))
    actor = TensorDictSequential(
        TensorDictModule(MLP(in_features=3, out_features=2, num_cells=[8]), [obs_key], ["logits"]),
        TanhModule(["logits"], [action_key], spec=spec))
    critic = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[8]), [obs_key, action_key],
                           ["state_action_value"])
    loss = TD3Loss(actor, critic, action_spec=spec, policy_noise=noise, noise_clip=noise)
    if action_key != "action":
        loss.set_keys(action=action_key)
    return loss


def _td3_value_losses(loss: TD3Loss, batch: TensorDict, seed: int = 5):
    """(fused, TorchRL) critic losses of ``batch``, the smoothing noise drawn from ``seed``."""
    fused = objectives_module.make_objective(loss)
    assert isinstance(fused, objectives_module.TD3Objective)
    torch.manual_seed(seed)
    ours = fused(batch.clone(), False)[0]
    torch.manual_seed(seed)
    return ours, loss.value_loss(batch.clone())[0]


def test_td3_fuses_a_renamed_action_key_given_plain_or_as_a_one_element_tuple():
    batch = _batch()
    batch.rename_key_("action", "act")
    for key in ("act", ("act",)):
        ours, theirs = _td3_value_losses(_td3_loss(action_key=key), batch)
        torch.testing.assert_close(ours, theirs)


def test_td3_clips_the_smoothed_target_action_to_both_bounds():
    """A smoothing noise of 1.5 pushes mu'(s') + eps past +1 and past -1 in some rows: the
    target must be TorchRL's, which clamps both ends."""
    loss = _td3_loss(noise=1.5)
    batch = _batch(32)
    torch.manual_seed(5)
    eps = (torch.randn_like(batch["action"]) * 1.5).clamp(-1.5, 1.5)
    with torch.no_grad():
        raw = loss.actor_network(batch["next"].clone())["action"] + eps
    assert bool((raw > 1).any()) and bool((raw < -1).any())
    ours, theirs = _td3_value_losses(loss, batch)
    torch.testing.assert_close(ours, theirs)


def test_a_nested_network_input_key_is_refused_naming_it_and_the_generic_objective_runs_it():
    nested = ("agent", "observation")
    loss = _td3_loss(obs_key=nested)
    with pytest.raises(_Unsupported, match=exact("nested network input key ('agent', 'observation')")):
        objectives_module.TD3Objective(loss)
    objective = objectives_module.make_objective(loss)
    assert isinstance(objective, LossModuleObjective)
    batch = _batch()
    batch[nested] = batch.pop("observation")
    batch["next", *nested] = batch.pop(("next", "observation"))
    torch.manual_seed(5)
    total, out = objective(batch.clone(), False)
    torch.manual_seed(5)
    torch.testing.assert_close(total, loss.value_loss(batch.clone())[0])
