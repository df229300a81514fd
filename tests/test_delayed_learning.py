"""DelayedLearning (paper Algorithm 1) with stock TorchRL envs, losses and trainer."""
from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Bounded, Composite, LazyTensorStorage, OneHot, TensorDictReplayBuffer, Unbounded
from torchrl.envs import (
    Compose,
    EnvBase,
    GymEnv,
    InitTracker,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.modules import MLP, Actor, ProbabilisticActor, QValueActor, TanhNormal, ValueOperator
from torchrl.objectives import DDPGLoss, DQNLoss, HardUpdate, SACLoss, TD3Loss, ValueEstimators
from torchrl.trainers import Trainer

from uav_torchrl.trainers import DelayedLearning

MAX_STEPS = (3, 4, 6)  # per-world episode lengths: episodes end at different steps
T = 5  # time steps per collected batch
N_BATCHES = 3


# ----------------------------------------------------------------- fixtures
def staggered_pendulum() -> TransformedEnv:
    def make(n):
        return lambda: TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(n))

    env = TransformedEnv(SerialEnv(len(MAX_STEPS), [make(n) for n in MAX_STEPS]), InitTracker())
    env.set_seed(0)
    return env


class ToyDiscreteEnv(EnvBase):
    """Batched two-action toy env: the observation counts the actions taken."""

    def __init__(self, batch: int = 2) -> None:
        super().__init__(batch_size=torch.Size([batch]))
        self.observation_spec = Composite(observation=Unbounded((batch, 2)), shape=(batch,))
        self.action_spec = OneHot(2, shape=(batch, 2))
        self.reward_spec = Unbounded((batch, 1))

    def _reset(self, tensordict):
        return TensorDict(observation=torch.zeros(*self.batch_size, 2), batch_size=self.batch_size)

    def _step(self, tensordict):
        a = tensordict["action"].float()
        return TensorDict(
            observation=tensordict["observation"] + a,
            reward=a[..., :1],
            done=torch.zeros(*self.batch_size, 1, dtype=torch.bool),
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed):
        return seed


class _Q(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = MLP(in_features=4, out_features=1, num_cells=[16])

    def forward(self, obs, act):
        return self.net(torch.cat([obs, act], -1))


def make_loss(kind: str, spec):
    critic = ValueOperator(_Q(), in_keys=["observation", "action"])
    if kind == "ddpg":
        actor = Actor(MLP(in_features=3, out_features=1, num_cells=[16]), spec=spec)
        loss = DDPGLoss(actor, critic, delay_actor=True, delay_value=True)
    elif kind == "td3":
        actor = Actor(MLP(in_features=3, out_features=1, num_cells=[16]), spec=spec)
        loss = TD3Loss(actor, critic, action_spec=spec, num_qvalue_nets=2)
    elif kind == "sac":
        net = nn.Sequential(MLP(in_features=3, out_features=2, num_cells=[16]), NormalParamExtractor())
        actor = ProbabilisticActor(
            TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=spec,
            distribution_class=TanhNormal,
        )
        loss = SACLoss(actor, critic, action_spec=spec)
    else:
        raise ValueError(kind)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    return loss, actor


def make_buffer(data) -> TensorDictReplayBuffer:
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    rb.extend(data.reshape(-1))
    return rb


@pytest.fixture(scope="module")
def pendulum_data():
    env = staggered_pendulum()
    data = env.rollout(8, break_when_any_done=False)
    env.close()
    return data


def ddpg_hook(pendulum_data, **kw) -> DelayedLearning:
    loss, _ = make_loss("ddpg", _SPEC)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    kw.setdefault("batch_size", 8)
    return DelayedLearning(loss, opt, make_buffer(pendulum_data), **kw)


_SPEC = Bounded(-2.0, 2.0, (1,))  # Pendulum-v1's action spec


def synthetic_batch(done: list[list[int]], step_count: list[list[int]] | None) -> TensorDict:
    d = torch.tensor(done, dtype=torch.bool).unsqueeze(-1)
    nxt = {"done": d}
    if step_count is not None:
        nxt["step_count"] = torch.tensor(step_count).unsqueeze(-1)
    return TensorDict(next=TensorDict(nxt, batch_size=d.shape[:2]), batch_size=d.shape[:2])


# ------------------------------------------------------------- book-keeping
def test_schedule_uses_step_count_at_episode_ends(pendulum_data):
    hook = ddpg_hook(pendulum_data)
    batch = synthetic_batch(
        done=[[0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 1]],
        step_count=[[3, 4, 5, 1, 2, 3], [1, 2, 3, 4, 5, 6], [1, 2, 1, 2, 3, 4]],
    )
    assert hook.schedule(batch) == 5 + 2 + 4
    assert hook.episodes_done == 3 and hook.frames_seen == 18
    assert hook.pending_updates == 11 and hook.updates_done == 0  # scheduling learns nothing


def test_schedule_running_counters_across_batches(pendulum_data):
    hook = ddpg_hook(pendulum_data, step_count_key=None)
    b1 = synthetic_batch(done=[[0, 1, 0, 0], [0, 0, 0, 0]], step_count=None)
    b2 = synthetic_batch(done=[[0, 0, 0, 1], [1, 0, 0, 0]], step_count=None)
    assert hook.schedule(b1) == 2  # world 0: episode of 2 steps
    assert hook.pending_steps == 2 + 4
    assert hook.schedule(b2) == (2 + 4) + (4 + 1)  # episodes spanning the two batches
    assert hook.pending_steps == 3 and hook.episodes_done == 3


def test_step_mode_counts_frames(pendulum_data):
    hook = ddpg_hook(pendulum_data, mode="step")
    metrics = hook(synthetic_batch(done=[[0, 0, 1], [0, 0, 0]], step_count=[[1, 2, 3], [4, 5, 6]]))
    assert metrics["updates"] == 6 and hook.updates_done == 6


def test_backlog_cap_and_min_buffer(pendulum_data):
    hook = ddpg_hook(pendulum_data, max_updates_per_call=4)
    batch = synthetic_batch(done=[[0, 1], [0, 1]], step_count=[[2, 3], [4, 5]])
    assert hook(batch)["updates"] == 4 and hook.pending_updates == 4
    assert hook(synthetic_batch(done=[[0, 0]], step_count=[[1, 2]]))["updates"] == 4
    assert hook.pending_updates == 0 and hook.updates_done == 8
    empty = DelayedLearning(hook.loss_module, hook.optimizers, TensorDictReplayBuffer(
        storage=LazyTensorStorage(10)), target_updater=hook.target_updater, batch_size=8)
    assert empty(batch)["updates"] == 0 and empty.dropped_updates == 8


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mode="burst"), "mode must be 'episode' or 'step', got 'burst'"),
        (dict(target_update_interval=0), "target_update_interval must be >= 1, got 0"),
        (dict(tau=1.5), "tau must be in \\(0, 1\\], got 1.5"),
        (dict(batch_size=0), "batch_size must be >= 1 or None, got 0"),
    ],
)
def test_bad_arguments(pendulum_data, kwargs, match):
    with pytest.raises(ValueError, match=match):
        ddpg_hook(pendulum_data, **kwargs)


# -------------------------------------------------------- soft update every K
def test_soft_update_every_k_with_tau_blend(pendulum_data):
    k, tau = 3, 0.2
    hook = ddpg_hook(pendulum_data, target_update_interval=k, tau=tau)
    loss = hook.loss_module
    hook.schedule(synthetic_batch(done=[[1]], step_count=[[10]]))
    target = loss.target_value_network_params.clone()
    target_actor = loss.target_actor_network_params.clone()
    for u in range(1, 11):
        hook.run_updates(1)
        online = loss.value_network_params.detach().clone()
        online_actor = loss.actor_network_params.detach().clone()
        new = loss.target_value_network_params.clone()
        new_actor = loss.target_actor_network_params.clone()
        if u % k == 0:
            expected = target.apply(lambda t, o: (1 - tau) * t + tau * o, online)
            expected_actor = target_actor.apply(lambda t, o: (1 - tau) * t + tau * o, online_actor)
            assert not (new == target).all()
        else:
            expected, expected_actor = target, target_actor
        for a, b in zip(new.values(True, True), expected.values(True, True)):
            torch.testing.assert_close(a, b)
        for a, b in zip(new_actor.values(True, True), expected_actor.values(True, True)):
            torch.testing.assert_close(a, b)
        target, target_actor = new, new_actor
    assert hook.target_updates == 10 // k and hook.pending_updates == 0


# ------------------------------------------- losses, collector, update counts
def _finished_steps(batch) -> int:
    done = batch["next", "done"].squeeze(-1)
    return int(batch["next", "step_count"].squeeze(-1)[done].sum())


@pytest.mark.parametrize(
    "kind, step_count_key",
    [("ddpg", ("next", "step_count")), ("td3", ("next", "step_count")),
     ("sac", ("next", "step_count")), ("ddpg", None)],  # None: running per-world counters
)
def test_updates_equal_finished_episode_lengths(kind, step_count_key):
    torch.manual_seed(0)
    env = staggered_pendulum()
    loss, actor = make_loss(kind, env.action_spec_unbatched)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    hook = DelayedLearning(
        loss, opt, rb, batch_size=16, target_update_interval=5, tau=0.05,
        step_count_key=step_count_key, extend_buffer=True,
    )
    before = [p.detach().clone() for p in loss.parameters()]
    collector = Collector(env, actor, frames_per_batch=len(MAX_STEPS) * T,
                          total_frames=len(MAX_STEPS) * T * N_BATCHES)
    for batch in collector:
        expected = _finished_steps(batch)
        metrics = hook(batch)
        assert metrics["updates"] == expected
        assert metrics["episodes"] == batch["next", "done"].sum().item()
        if expected:
            assert all(k in metrics for k in loss.out_keys if k.startswith("loss"))
    collector.shutdown()
    # world with max_steps m finishes floor(15 / m) episodes of m steps in 15 steps
    total = sum(m * ((T * N_BATCHES) // m) for m in MAX_STEPS)
    assert hook.updates_done == total == 39
    assert hook.pending_steps == len(MAX_STEPS) * T * N_BATCHES - total
    assert hook.target_updates == total // 5
    assert any(not torch.equal(a, p) for a, p in zip(before, loss.parameters()))


def test_dqn_on_discrete_toy_env():
    env = TransformedEnv(ToyDiscreteEnv(2), Compose(StepCounter(4), InitTracker()))
    spec = env.action_spec_unbatched
    qnet = QValueActor(MLP(in_features=2, out_features=2, num_cells=[8]),
                       in_keys=["observation"], spec=spec)
    loss = DQNLoss(qnet, delay_value=True, action_space=spec)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    hook = DelayedLearning(
        loss, opt, TensorDictReplayBuffer(storage=LazyTensorStorage(100)), batch_size=8,
        target_update_interval=4, target_updater=HardUpdate(loss, value_network_update_interval=1),
        extend_buffer=True,
    )
    collector = Collector(env, qnet, frames_per_batch=12, total_frames=24)
    counts = [hook(b)["updates"] for b in collector]
    collector.shutdown()
    assert counts == [8, 16]  # 12 steps/world: episodes end at steps 4, 8, 12
    assert hook.updates_done == 24 and hook.target_updates == 6
    online = loss.value_network_params.flatten_keys()
    target = loss.target_value_network_params.flatten_keys()
    for k in online.keys():  # 24 is a multiple of K: hard copy just happened
        torch.testing.assert_close(online[k].data, target[k])


# ----------------------------------------------------------- trainer & state
def test_trainer_hook_and_checkpoint():
    torch.manual_seed(0)
    env = staggered_pendulum()
    loss, actor = make_loss("ddpg", env.action_spec_unbatched)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    frames = len(MAX_STEPS) * T
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames * N_BATCHES)
    trainer = Trainer(
        collector=collector, total_frames=frames * N_BATCHES, frame_skip=1,
        optim_steps_per_batch=1, loss_module=loss, optimizer=None, progress_bar=False,
    )

    def extend(batch):
        rb.extend(batch.reshape(-1))
        return batch

    trainer.register_op("batch_process", extend)  # before the hook: store, then learn
    hook = DelayedLearning(loss, opt, rb, batch_size=16, target_update_interval=5)
    hook.register(trainer)
    assert trainer.optim_steps_per_batch == 0  # the trainer's own loop stays idle
    trainer.train()
    assert hook.updates_done == 39 and len(rb) == frames * N_BATCHES
    assert trainer._modules["delayed_learning"] is hook  # checkpointed with the trainer
    assert trainer._optim_count == 0

    buf = io.BytesIO()
    torch.save(hook.state_dict(), buf)
    buf.seek(0)
    # a restarted run: fresh networks and learner, then the saved weights and learner state
    # (in this order: building a target updater copies online weights onto the targets)
    loss2, _ = make_loss("ddpg", env.action_spec_unbatched)
    opt2 = torch.optim.Adam(loss2.parameters(), lr=1e-3)
    resumed = DelayedLearning(loss2, opt2, rb, batch_size=16, target_update_interval=5)
    loss2.load_state_dict(loss.state_dict())
    resumed.load_state_dict(torch.load(buf, weights_only=False))
    for name in ("updates_done", "target_updates", "episodes_done", "frames_seen",
                 "pending_updates", "pending_steps"):
        assert getattr(resumed, name) == getattr(hook, name)
    assert resumed.last_metrics == hook.last_metrics
    s1, s2 = opt.state_dict()["state"], opt2.state_dict()["state"]
    assert s1.keys() == s2.keys()
    for k in s1:
        torch.testing.assert_close(s1[k]["exp_avg"], s2[k]["exp_avg"])
    # both continue identically: the next burst (7 updates, crossing the K = 5 boundary at
    # update 40) leaves the same online and target weights and the same counters
    nxt = synthetic_batch(done=[[0, 1]], step_count=[[6, 7]])
    for learner in (hook, resumed):
        torch.manual_seed(1)  # the same mini-batches for both
        assert learner.on_batch(nxt.clone())["updates"] == 7
    assert (resumed.updates_done, resumed.target_updates) == (hook.updates_done, hook.target_updates)
    assert hook.updates_done == 46 and hook.target_updates == 9
    for (k, a), b in zip(loss.state_dict().items(), loss2.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)


def test_optimizer_intervals_step_actor_every_second_update():
    """TD3's delayed policy update via optimizer_intervals: the actor steps on even updates."""
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    actor = torch.nn.Linear(3, 1)
    critic = torch.nn.Linear(3, 1)

    class _Loss(torch.nn.Module):
        def forward(self, td):
            x = td["x"]
            return TensorDict({"loss_actor": actor(x).pow(2).mean(),
                               "loss_critic": critic(x).pow(2).mean()}, [])

    rb = ReplayBuffer(storage=LazyTensorStorage(16))
    rb.extend(TensorDict({"x": torch.randn(16, 3)}, [16]))
    opts = [torch.optim.SGD(actor.parameters(), lr=0.1), torch.optim.SGD(critic.parameters(), lr=0.1)]
    learner = DelayedLearning(_Loss(), opts, rb, batch_size=4, mode="step", tau=None,
                              optimizer_intervals=[2, 1])
    snapshots = []
    learner.schedule(synthetic_batch(done=[[0, 0, 0, 0]], step_count=None))  # 4 frames: 4 updates
    for _ in range(4):
        before_a, before_c = actor.weight.clone(), critic.weight.clone()
        learner.run_updates(1)
        snapshots.append((not torch.equal(before_a, actor.weight),
                          not torch.equal(before_c, critic.weight)))
    assert snapshots == [(False, True), (True, True), (False, True), (True, True)]
    with pytest.raises(ValueError, match="optimizer_intervals"):
        DelayedLearning(_Loss(), opts, rb, optimizer_intervals=[0, 1])


def test_schedule_composes_any_update_callable():
    """The hook only decides n; the update it is given does the learning (here a recorder)."""
    calls = []

    def update(n):
        calls.append(n)
        return {"loss_x": torch.tensor(float(n))}

    episodes = DelayedLearning(update, replay_buffer=[0] * 10)
    metrics = episodes(synthetic_batch(done=[[0, 1], [1, 0]], step_count=[[4, 5], [7, 1]]))
    assert calls == [5 + 7] and metrics["updates"] == 12 and metrics["loss_x"] == 12.0
    per_step = DelayedLearning(update, mode="step", replay_buffer=[0] * 10, min_buffer_size=11)
    assert per_step(synthetic_batch(done=[[0, 1]], step_count=[[1, 2]]))["updates"] == 0
    assert calls == [12] and per_step.dropped_updates == 2  # buffer below min_buffer_size
    with pytest.raises(TypeError, match="needs an update"):
        DelayedLearning(42)
