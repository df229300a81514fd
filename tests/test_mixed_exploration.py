"""MixedExploration (paper Algorithm 3) on stock TorchRL pieces only."""
from __future__ import annotations

import io
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Bounded, Categorical, OneHot, Unbounded
from torchrl.envs import Compose, GymEnv, InitTracker, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from uav_torchrl.modules import MixedExploration

SPEC = Bounded(-2.0, 2.0, (1,))
RANDOM = ExplorationType.RANDOM


def _td(batch: int, *, action: float = 0.0, is_init: bool = False) -> TensorDict:
    return TensorDict(
        action=torch.full((batch, 1), action),
        is_init=torch.full((batch, 1), is_init),
        batch_size=[batch],
    )


# ------------------------------------------------------------------ annealing
@pytest.mark.parametrize("k", [0, 1, 7, 1000, 12_000, 12_498, 12_499, 50_000])
def test_eps_closed_form(k):
    m = MixedExploration(SPEC)
    m.step(k)
    expected = max(0.5 - k * 1e-4 * 0.4, 1e-4)
    assert m.eps.item() == pytest.approx(expected, rel=1e-6, abs=1e-9)
    assert m.frames.item() == k


def test_eps_steps_accumulate_like_one_big_step():
    a, b = MixedExploration(SPEC), MixedExploration(SPEC)
    for n in [3, 0, 100, 2_000, 11_000]:
        a.step(n)
    b.step(13_103)
    assert a.eps.item() == b.eps.item()
    assert a.eps.item() == pytest.approx(1e-4)


def test_eps_init_zero_is_pure_ou():
    m = MixedExploration(SPEC, eps_init=0.0, seed=0, uniform_key="uniform")
    m.step(10)
    assert m.eps.item() == 0.0
    with set_exploration_type(RANDOM):
        out = m(_td(4096, is_init=True))
    assert not out["uniform"].any()
    # first OU step from 0: noise = sigma * W, so actions are spread, not constant
    assert out["action"].std().item() == pytest.approx(0.4, rel=0.1)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(ou_sigma=-1), "ou_sigma must be >= 0, got -1"),
        (dict(eps_init=1.5), "eps_init must be in \\[0, 1\\], got 1.5"),
        (dict(ou_dt=0), "ou_dt must be > 0, got 0"),
        (dict(eps_lr=-0.1), "eps_lr must be >= 0, got -0.1"),
        (dict(generator=torch.Generator(), seed=1), "either generator or seed"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MixedExploration(SPEC, **kwargs)


def test_unbounded_spec_rejected():
    with pytest.raises(ValueError, match="UnboundedContinuous"):
        MixedExploration(Unbounded((1,)))


def test_step_rejects_negative():
    with pytest.raises(ValueError, match="frames must be a non-negative integer, got -3"):
        MixedExploration(SPEC).step(-3)


# ---------------------------------------------------------------- branch rate
@pytest.mark.parametrize("eps", [0.05, 0.3, 0.5, 0.9])
def test_uniform_branch_rate(eps):
    n = 40_000
    m = MixedExploration(SPEC, eps_init=eps, seed=1234, uniform_key="uniform")
    with set_exploration_type(RANDOM):
        out = m(_td(n, is_init=True))
    rate = out["uniform"].float().mean().item()
    # 6 standard errors: a flake has probability ~1e-9, a wrong rate of 10% relative fails
    assert rate == pytest.approx(eps, abs=6 * math.sqrt(eps * (1 - eps) / n))
    uni = out["action"][out["uniform"]]
    assert (uni >= -2).all() and (uni <= 2).all()
    # uniform on [-2, 2]: mean 0, variance 16/12
    assert uni.mean().item() == pytest.approx(0.0, abs=0.1)
    assert uni.var().item() == pytest.approx(16 / 12, rel=0.1)


@pytest.mark.parametrize("spec", [Categorical(4), OneHot(4)])
def test_discrete_specs(spec):
    n = 20_000
    m = MixedExploration(spec, eps_init=0.25, seed=0, uniform_key="uniform")
    # actor always picks action 0
    greedy = torch.zeros(n, dtype=torch.long)
    if isinstance(spec, OneHot):
        greedy = torch.nn.functional.one_hot(greedy, 4).bool()
    with set_exploration_type(RANDOM):
        out = m(TensorDict(action=greedy.clone(), batch_size=[n]))
    action = out["action"]
    assert spec.is_in(action)
    idx = action if isinstance(spec, Categorical) else action.long().argmax(-1)
    # greedy rows unchanged (no OU on discrete actions)
    assert (idx[~out["uniform"]] == 0).all()
    assert out["uniform"].float().mean().item() == pytest.approx(0.25, abs=0.02)
    counts = torch.bincount(idx[out["uniform"]], minlength=4).float()
    assert (counts / counts.sum()).tolist() == pytest.approx([0.25] * 4, abs=0.03)


def test_actions_clipped_to_spec():
    m = MixedExploration(SPEC, eps_init=0.0, ou_sigma=5.0, seed=0)
    with set_exploration_type(RANDOM):
        out = m(_td(1000, action=1.9, is_init=True))
    assert out["action"].max().item() == pytest.approx(2.0)
    assert out["action"].min().item() >= -2.0


# ------------------------------------------------------------------------- OU
def test_ou_update_and_per_world_reset_exact():
    theta, sigma, mu, dt = 0.15, 0.4, 0.1, 0.5
    gen = torch.Generator().manual_seed(7)
    m = MixedExploration(
        SPEC, eps_init=0.0, ou_mu=mu, ou_theta=theta, ou_sigma=sigma, ou_dt=dt, generator=gen
    )
    td = _td(3)
    prev = torch.tensor([[0.3], [-0.2], [1.0]])
    td["_mixed_ou_noise"] = prev.clone()
    td["is_init"] = torch.tensor([[True], [False], [False]])
    ref = torch.Generator().manual_seed(7)
    with set_exploration_type(RANDOM):
        out = m(td)
    # documented draw order: rand([B]) for the branch, rand([B, 1]) uniform, randn([B, 1]) OU
    torch.rand(3, generator=ref)
    torch.rand(3, 1, generator=ref)
    w = torch.randn(3, 1, generator=ref)
    start = torch.where(td["is_init"], torch.zeros_like(prev), prev)
    expected = start + theta * (mu - start) * dt + sigma * math.sqrt(dt) * w
    torch.testing.assert_close(out["_mixed_ou_noise"], expected)
    torch.testing.assert_close(out["action"], expected.clamp(-2, 2))


def test_ou_resets_at_episode_start_with_collector():
    # sigma = 0 makes the OU process deterministic: N_t = 1 - 0.5**(t+1) from N = 0 at
    # each episode start, with a zero actor; a missed reset keeps growing towards 1.
    env = TransformedEnv(
        SerialEnv(2, lambda: GymEnv("Pendulum-v1")), Compose(StepCounter(3), InitTracker())
    )
    actor = TensorDictModule(
        lambda obs: torch.zeros(*obs.shape[:-1], 1), in_keys=["observation"], out_keys=["action"]
    )
    explore = MixedExploration(
        env.action_spec_unbatched, eps_init=0.0, ou_mu=1.0, ou_theta=0.5, ou_sigma=0.0
    )
    collector = Collector(
        env,
        TensorDictSequential(actor, explore),
        frames_per_batch=16,
        total_frames=16,
        exploration_type=RANDOM,
    )
    batch = next(iter(collector))
    collector.shutdown()
    t = batch["step_count"].squeeze(-1).float()  # steps already taken in this episode
    expected = 1 - 0.5 ** (t + 1)
    torch.testing.assert_close(batch["action"].squeeze(-1), expected)
    assert batch["is_init"].sum() >= 4  # several episode starts were crossed


# ------------------------------------------------------------ exploration type
@pytest.mark.parametrize(
    "etype", [ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN]
)
def test_non_random_modes_pass_through(etype):
    m = MixedExploration(SPEC, eps_init=0.2, seed=0)
    twin = MixedExploration(SPEC, eps_init=0.2, seed=0)
    td = _td(64, action=0.7, is_init=True)
    with set_exploration_type(etype):
        out = m(td.clone())
    assert (out["action"] == 0.7).all()
    assert set(out.keys()) == set(td.keys())
    # nothing advanced: no random draw, no OU step. The module explores afterwards exactly
    # as an untouched twin with the same seed does.
    td = _td(64, action=0.7, is_init=False)
    with set_exploration_type(RANDOM):
        for _ in range(3):
            torch.testing.assert_close(m(td.clone())["action"], twin(td.clone())["action"],
                                       rtol=0, atol=0)


# ---------------------------------------------------------------------- state
def _run(m: MixedExploration, steps: int, td: TensorDict) -> list[torch.Tensor]:
    actions = []
    with set_exploration_type(RANDOM):
        for _ in range(steps):
            td = m(td)
            actions.append(td["action"].clone())
            td["action"] = torch.zeros_like(td["action"])
            td["is_init"] = torch.zeros_like(td["is_init"])
            m.step(4)
    return actions


@pytest.mark.parametrize("carry_noise_in_td", [True, False])
def test_state_round_trip(carry_noise_in_td):
    m1 = MixedExploration(SPEC, eps_init=0.5, seed=3)
    td = _td(8, is_init=True)
    _run(m1, 5, td)
    buf = io.BytesIO()
    torch.save(m1.state_dict(), buf)
    buf.seek(0)
    m2 = MixedExploration(SPEC, eps_init=0.5, seed=999)  # different seed: must be overwritten
    m2.load_state_dict(torch.load(buf))
    assert m2.eps.item() == m1.eps.item() and m2.frames.item() == m1.frames.item() == 20
    if carry_noise_in_td:
        td1, td2 = td.clone(), td.clone()
    else:  # e.g. resuming with a fresh tensordict: the module's own copy is used
        td1, td2 = td.exclude("_mixed_ou_noise"), td.exclude("_mixed_ou_noise")
    a1, a2 = _run(m1, 6, td1), _run(m2, 6, td2)
    for x, y in zip(a1, a2):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert m2.eps.item() == m1.eps.item()
