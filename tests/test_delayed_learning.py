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


# ------------------------------------------- gates, metrics, batch layouts, state (fast)
class _RecordingUpdate:
    """A stand-in :class:`Update`: counts updates, one target update every ``k``, keeps state."""

    def __init__(self, source=None, k: int = 3) -> None:
        self.source, self.k = source, k
        self.calls: list[int] = []
        self.loaded: list[dict] = []
        self.updates_done = self.target_updates = 0

    def __call__(self, n: int) -> dict[str, torch.Tensor]:
        self.calls.append(n)
        self.updates_done += n
        self.target_updates = self.updates_done // self.k
        return {"loss_q": torch.tensor(float(n))}

    def state_dict(self, *, optimizers: bool = True) -> dict:
        return {"updates_done": self.updates_done, "target_updates": self.target_updates,
                "with_optimizers": optimizers}

    def load_state_dict(self, state) -> None:
        self.loaded.append(dict(state))
        self.updates_done, self.target_updates = state["updates_done"], state["target_updates"]


def _one_episode(steps: int) -> TensorDict:
    return synthetic_batch(done=[[0] * (steps - 1) + [1]], step_count=[list(range(1, steps + 1))])


def test_min_buffer_gate_boundaries():
    # a buffer of exactly min_buffer_size items learns; one item fewer drops the backlog
    up = _RecordingUpdate(source=[0] * 5)
    assert DelayedLearning(up, min_buffer_size=5)(_one_episode(3))["updates"] == 3
    short = DelayedLearning(_RecordingUpdate(source=[0] * 4), min_buffer_size=5)
    assert short(_one_episode(1))["updates"] == 0  # a backlog of 1 is dropped too
    assert short.update.calls == [] and short.dropped_updates == 1
    assert short.pending_updates == 0
    assert short(_one_episode(2))["updates"] == 0
    assert short.dropped_updates == 3 and short.pending_updates == 0  # drops accumulate
    # min_buffer_size = 0 still needs one item; an empty buffer drops
    assert DelayedLearning(_RecordingUpdate(source=[0]), min_buffer_size=0)(_one_episode(2))[
        "updates"] == 2
    empty = DelayedLearning(_RecordingUpdate(source=[]), min_buffer_size=0)
    assert empty(_one_episode(2))["updates"] == 0 and empty.dropped_updates == 2


def test_run_updates_of_zero_keeps_the_backlog():
    hook = DelayedLearning(_RecordingUpdate(source=[]), min_buffer_size=5)
    hook.schedule(_one_episode(4))
    assert hook.run_updates(0)["updates"] == 0
    assert hook.pending_updates == 4 and hook.dropped_updates == 0  # nothing asked, nothing dropped
    hook.replay_buffer = [0] * 5
    assert hook.run_updates(3)["updates"] == 3 and hook.pending_updates == 1


def test_metrics_of_a_burst():
    up = _RecordingUpdate(source=[0] * 10, k=3)
    hook = DelayedLearning(up)
    m1 = hook(_one_episode(4))  # 4 updates: target updates at 3
    assert m1 == {"updates": 4.0, "target_updates": 1.0, "updates_total": 4.0,
                  "pending_updates": 0.0, "loss_q": 4.0, "episodes": 1.0, "pending_steps": 0.0}
    batch = synthetic_batch(done=[[0, 1, 0]], step_count=[[1, 2, 1]])
    m2 = hook(batch)  # 2 more: updates 5, 6 -> target update at 6 (2 in total, 1 now)
    assert m2["target_updates"] == 1.0 and m2["updates_total"] == 6.0
    assert m2["pending_steps"] == 1.0 and hook.last_metrics == m2
    log = hook._log_hook()
    assert log["delayed_learning/updates"] == 2.0 and log["delayed_learning/pending_steps"] == 1.0


def test_episode_lengths_for_1d_and_3d_batches_without_step_count():
    # an unbatched env's [T] rollout: one running counter
    hook = DelayedLearning(_RecordingUpdate(source=[0]), step_count_key=None)
    d = TensorDict(next=TensorDict(done=torch.tensor([[0], [1], [0], [0]], dtype=torch.bool),
                                   batch_size=[4]), batch_size=[4])
    assert hook.schedule(d) == 2 and hook.pending_steps == 2
    assert hook.schedule(d) == 2 + 2 and hook.pending_steps == 2
    # [2, 2, T] worlds (e.g. two collectors of two worlds): counters per world
    hook = DelayedLearning(_RecordingUpdate(source=[0]), step_count_key=None)
    done = torch.tensor([[[0, 1, 0], [0, 0, 0]], [[1, 0, 1], [0, 0, 1]]], dtype=torch.bool)
    b = TensorDict(next=TensorDict(done=done.unsqueeze(-1), batch_size=[2, 2, 3]),
                   batch_size=[2, 2, 3])
    assert hook.schedule(b) == 2 + (1 + 2) + 3 and hook.episodes_done == 4
    assert hook.pending_steps == 12 - 8
    # running (1, 3, 0, 0) after the first batch; world (0, 1) has not finished yet
    assert hook.schedule(b) == (1 + 2) + 0 + (0 + 3) + (0 + 3) and hook.pending_steps == 1 + 6
    # the default step_count_key, absent from the batch: the same running counters
    hook = DelayedLearning(_RecordingUpdate(source=[0]))
    assert hook.schedule(b) == 8 and hook.pending_steps == 4


def test_batch_with_no_time_dim_needs_a_step_counter():
    td = TensorDict(next=TensorDict(done=torch.ones(1, dtype=torch.bool), batch_size=[]),
                    batch_size=[])
    with pytest.raises(ValueError, match="^cannot find episode lengths in a batch with no time "
                       "dim and no \\('next', 'step_count'\\) entry; add a StepCounter to the env$"):
        DelayedLearning(_RecordingUpdate(source=[0])).schedule(td)
    with pytest.raises(ValueError, match="add a StepCounter to the env"):
        DelayedLearning(_RecordingUpdate(source=[0]), step_count_key=None).schedule(td)


def test_trailing_dims_of_done_and_step_count():
    # per-agent flags [W, T, 2]: an episode ends where any is set; its length is the first entry
    done = torch.tensor([[[0, 0], [0, 1], [0, 0]], [[0, 0], [0, 0], [1, 1]]], dtype=torch.bool)
    sc = torch.tensor([[[1, 1], [2, 2], [1, 1]], [[5, 5], [6, 6], [7, 7]]], dtype=torch.float32)
    b = TensorDict(next=TensorDict(done=done, step_count=sc, batch_size=[2, 3]), batch_size=[2, 3])
    hook = DelayedLearning(_RecordingUpdate(source=[0]))
    new = hook.schedule(b)
    assert new == 2 + 7 and type(new) is int and type(hook.episodes_done) is int  # python ints
    assert hook.episodes_done == 2


def test_state_round_trip_keeps_running_counters_and_metrics():
    b1 = synthetic_batch(done=[[0, 1, 0], [0, 0, 0]], step_count=None)
    b2 = synthetic_batch(done=[[0, 0, 1], [1, 0, 0]], step_count=None)
    a = DelayedLearning(_RecordingUpdate(source=[0]), step_count_key=None,
                        checkpoint_optimizers=False)
    a(b1)
    state = a.state_dict()
    assert torch.equal(state["running"], torch.tensor([1, 3]))
    assert state["update"] == {"updates_done": 2, "target_updates": 0, "with_optimizers": False}
    b = DelayedLearning(_RecordingUpdate(source=[0]), step_count_key=None)
    b.load_state_dict(state)
    assert b.last_metrics == a.last_metrics and b.update.updates_done == 2
    a._running += 100  # the state holds a copy ...
    assert torch.equal(state["running"], torch.tensor([1, 3]))
    a.load_state_dict(state)
    state["running"] += 100  # ... and so does the loaded learner
    assert a(b2) == b(b2) and b.last_metrics["updates"] == (1 + 3) + (3 + 1)
    # an older state without last_metrics, from a learner with a plain callable update
    plain = DelayedLearning(lambda n: {}, replay_buffer=[0], step_count_key=None)
    s = plain.state_dict()
    assert "update" not in s and s["running"] is None
    del s["last_metrics"]
    c = DelayedLearning(_RecordingUpdate(source=[0]), step_count_key=None)
    c.load_state_dict(s)
    assert c.last_metrics == {} and c._running is None
    assert c.update.loaded == []  # nothing to give the update


def test_pre_update_checkpoints_are_converted():
    """Checkpoints written before the update was split out held its counters at the top."""
    legacy = {"updates_done": 40, "episodes_done": 5, "frames_seen": 60, "episode_steps_done": 40,
              "pending_updates": 0, "dropped_updates": 0, "running": None,
              "target_updates": 8, "optimizers": ["opt-state"], "target_updater": "tu-state"}
    hook = DelayedLearning(_RecordingUpdate(source=[0]))
    hook.load_state_dict(legacy)
    assert hook.update.loaded == [{"updates_done": 40, "target_updates": 8,
                                   "optimizers": ["opt-state"], "target_updater": "tu-state"}]
    assert hook.target_updates == 8 and hook.updates_done == 40
    del legacy["optimizers"], legacy["target_updater"]
    hook = DelayedLearning(_RecordingUpdate(source=[0]))
    hook.load_state_dict(legacy)
    assert hook.update.loaded == [{"updates_done": 40, "target_updates": 8}]


def test_collector_mask_counts_only_the_valid_frames():
    b = synthetic_batch(done=[[0, 0, 0], [0, 0, 0]], step_count=[[1, 2, 3], [1, 2, 3]])
    b["collector", "mask"] = torch.tensor([[True, True, False], [True, False, False]])
    hook = DelayedLearning(_RecordingUpdate(source=[0]), mode="step")
    assert hook.schedule(b) == 3 and hook.frames_seen == 3 and type(hook.frames_seen) is int
    assert hook.schedule(synthetic_batch(done=[[0, 0]], step_count=[[1, 2]])) == 2  # no mask


def test_init_arguments_and_defaults():
    with pytest.raises(ValueError, match="^max_updates_per_call must be >= 1 or None, got 0$"):
        DelayedLearning(_RecordingUpdate(), max_updates_per_call=0)
    with pytest.raises(ValueError, match="^min_buffer_size must be >= 0, got -1$"):
        DelayedLearning(_RecordingUpdate(), min_buffer_size=-1)
    with pytest.raises(ValueError, match="^DelayedLearning\\(loss, optimizer, replay_buffer\\): "
                       "no replay_buffer$"):
        DelayedLearning(torch.nn.Linear(1, 1), torch.optim.SGD(torch.nn.Linear(1, 1).parameters(), 0.1))
    one = DelayedLearning(_RecordingUpdate(source=[0]), max_updates_per_call=1)
    assert one(_one_episode(3))["updates"] == 1 and one.pending_updates == 2
    # the default min_buffer_size (1): one stored item is enough
    assert DelayedLearning(_RecordingUpdate(source=[0]))(_one_episode(2))["updates"] == 2
    # an update with no source and no replay_buffer given: no buffer gate
    bare = DelayedLearning(lambda n: {"loss": torch.tensor(1.0)})
    assert bare.replay_buffer is None and bare(_one_episode(2))["updates"] == 2
    fresh = DelayedLearning(_RecordingUpdate(source=[0]))
    assert fresh.last_metrics == {} and fresh._log_hook() == {}
    assert fresh.state_dict()["last_metrics"] == {}


class _SharedLoss(torch.nn.Module):
    """Actor and critic losses that both reach the actor (a shared part, as with an encoder)."""

    def __init__(self, actor, critic) -> None:
        super().__init__()
        self.actor, self.critic = actor, critic

    def forward(self, td):
        x = td["x"]
        return TensorDict({"loss_actor": self.actor(x).pow(2).mean(),
                           "loss_critic": (self.critic(x) + self.actor(x)).pow(2).mean()}, [])


def _who_steps(optimizer_form: str, intervals, n: int = 4, shared: bool = True,
               **kw) -> list[tuple[bool, bool]]:
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    torch.manual_seed(0)
    actor, critic = torch.nn.Linear(3, 1), torch.nn.Linear(3, 1)
    rb = ReplayBuffer(storage=LazyTensorStorage(16))
    rb.extend(TensorDict({"x": torch.randn(16, 3)}, [16]))
    opts = [torch.optim.SGD(actor.parameters(), lr=0.1), torch.optim.SGD(critic.parameters(), lr=0.1)]
    if optimizer_form == "dict":
        opts = dict(actor=opts[0], critic=opts[1])
    loss = _SharedLoss(actor, critic)
    if not shared:  # the actor only in loss_actor
        loss.forward = lambda td: TensorDict({"loss_actor": actor(td["x"]).pow(2).mean(),
                                              "loss_critic": critic(td["x"]).pow(2).mean()}, [])
    learner = DelayedLearning(loss, opts, rb, batch_size=4, mode="step",
                              tau=None, optimizer_intervals=intervals, **kw)
    learner.schedule(synthetic_batch(done=[[0] * n], step_count=None))
    steps = []
    for _ in range(n):
        before_a, before_c = actor.weight.clone(), critic.weight.clone()
        learner.run_updates(1)
        steps.append((not torch.equal(before_a, actor.weight),
                      not torch.equal(before_c, critic.weight)))
    return steps


@pytest.mark.parametrize("form", ["list", "dict"])
def test_delayed_optimizer_skips_the_critic_only_updates(form):
    """With a part shared by both losses, the delayed optimizer must not step on critic-only
    updates even though its parameters have gradients there."""
    assert _who_steps(form, [2, 1]) == [(False, True), (True, True)] * 2
    assert _who_steps(form, None) == [(True, True)] * 4  # no intervals: no delay at all
    # ... and every update is a policy update (the actor loss is in each one)
    assert _who_steps(form, None, shared=False) == [(True, True)] * 4
    assert _who_steps(form, [2, 1], shared=False) == [(False, True), (True, True)] * 2


def test_optimizer_intervals_validation():
    for bad in ([True, 1], [1.5, 1], [2]):
        with pytest.raises(ValueError, match="optimizer_intervals must hold one integer >= 1 per "
                           "optimizer \\(2\\), got"):
            _who_steps("list", bad)
    with pytest.raises(ValueError, match="the delayed optimizers must share one interval .*"
                       "got \\[2, 3\\]"):
        _who_steps("list", [2, 3])


def test_legacy_form_passes_its_settings_to_the_update(pendulum_data):
    hook = ddpg_hook(pendulum_data, clip_grad_norm=0.5, device="cpu")
    assert hook.update.clip_grad_norm == 0.5 and hook.update.device == "cpu"
    loss, _ = make_loss("ddpg", _SPEC)
    default = DelayedLearning(loss, torch.optim.Adam(loss.parameters()), make_buffer(pendulum_data))
    # the paper's N = 256, K = 200, tau = 0.01
    assert (default.update.batch_size, default.update.target_update_interval) == (256, 200)
    assert default.update.tau == 0.01 and default.update.clip_grad_norm is None
