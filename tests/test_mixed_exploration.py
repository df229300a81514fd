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

from torchrl.modules import EGreedyModule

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


def test_stock_egreedy_annealing_is_not_the_paper_schedule():
    """What TorchRL's pair cannot do, hence the one hand-written part: the paper's schedule.

    EGreedyModule anneals by repeated float32 decrements (a Python loop of ``frames``
    iterations per ``step``); even given the paper's slope it drifts from
    ``max(eps_0 - t * 4e-5, eps_min)``.
    """
    slope = 1e-4 * 0.4
    stock = EGreedyModule(SPEC, eps_init=0.5, eps_end=1e-4, annealing_num_steps=(0.5 - 1e-4) / slope)
    ours = MixedExploration(SPEC)
    for n in [1000, 5000, 4000]:
        stock.step(n)
        ours.step(n)
    paper = 0.5 - 10_000 * slope
    assert ours.eps.item() == pytest.approx(paper, rel=1e-6)
    assert stock.eps.item() != pytest.approx(paper, rel=1e-4)


def test_eps_init_zero_is_pure_ou_and_draws_only_the_ou_noise():
    m = MixedExploration(SPEC, eps_init=0.0)
    m.step(10)
    assert m.eps.item() == 0.0
    torch.manual_seed(0)
    with set_exploration_type(RANDOM):
        out = m(_td(4096, is_init=True))
    after = torch.get_rng_state()
    torch.manual_seed(0)
    w = torch.randn(4096, 1)  # first OU step from 0: noise = sigma * W, nothing else drawn
    torch.testing.assert_close(out["action"], (0.4 * w).clamp(-2, 2))
    assert torch.equal(torch.get_rng_state(), after)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(ou_sigma=-1), "ou_sigma must be >= 0, got -1"),
        (dict(eps_init=1.5), "eps_init must be in \\[0, 1\\], got 1.5"),
        (dict(ou_dt=0), "ou_dt must be > 0, got 0"),
        (dict(eps_lr=-0.1), "eps_lr must be >= 0, got -0.1"),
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
    torch.manual_seed(1234)
    m = MixedExploration(SPEC, eps_init=eps, ou_enabled=False)
    with set_exploration_type(RANDOM):
        out = m(_td(n, action=0.7, is_init=True))
    uniform = out["action"] != 0.7  # a uniform draw equals 0.7 with probability 0
    rate = uniform.float().mean().item()
    # 6 standard errors: a flake has probability ~1e-9, a wrong rate of 10% relative fails
    assert rate == pytest.approx(eps, abs=6 * math.sqrt(eps * (1 - eps) / n))
    uni = out["action"][uniform]
    assert (uni >= -2).all() and (uni <= 2).all()
    # uniform on [-2, 2]: mean 0, variance 16/12
    assert uni.mean().item() == pytest.approx(0.0, abs=0.1)
    assert uni.var().item() == pytest.approx(16 / 12, rel=0.1)


@pytest.mark.parametrize("spec", [Categorical(4), OneHot(4)])
def test_discrete_specs(spec):
    n = 20_000
    torch.manual_seed(0)
    m = MixedExploration(spec, eps_init=0.25)
    assert m.ou is None  # no OU on discrete actions
    greedy = torch.zeros(n, dtype=torch.long)  # the actor always picks action 0
    if isinstance(spec, OneHot):
        greedy = torch.nn.functional.one_hot(greedy, 4).bool()
    with set_exploration_type(RANDOM):
        out = m(TensorDict(action=greedy.clone(), batch_size=[n]))
    action = out["action"]
    assert spec.is_in(action)
    idx = action if isinstance(spec, Categorical) else action.long().argmax(-1)
    # P(a = 0) = 0.75 + 0.25 / 4, P(a = k) = 0.25 / 4 for k = 1, 2, 3
    freq = torch.bincount(idx, minlength=4).float() / n
    assert freq.tolist() == pytest.approx([0.8125, 0.0625, 0.0625, 0.0625], abs=0.015)


def test_actions_clipped_to_spec():
    m = MixedExploration(SPEC, eps_init=0.0, ou_sigma=5.0)
    with set_exploration_type(RANDOM):
        out = m(_td(1000, action=1.9, is_init=True))
    assert out["action"].max().item() == pytest.approx(2.0)
    assert out["action"].min().item() >= -2.0


# ------------------------------------------------------------------------- OU
def test_algorithm_3_exact_with_per_world_reset():
    theta, sigma, mu, dt, eps = 0.15, 0.4, 0.1, 0.5, 0.5
    m = MixedExploration(SPEC, eps_init=eps, ou_mu=mu, ou_theta=theta, ou_sigma=sigma, ou_dt=dt)
    n = 64
    action = torch.linspace(-1.5, 1.5, n).unsqueeze(-1)
    prev = torch.linspace(1.0, -1.0, n).unsqueeze(-1)
    is_init = torch.arange(n).unsqueeze(-1) % 3 == 0
    td = TensorDict(action=action.clone(), is_init=is_init, _ou_prev_noise=prev.clone(),
                    _ou_steps=torch.ones(n, dtype=torch.long), batch_size=[n])
    torch.manual_seed(7)
    with set_exploration_type(RANDOM):
        out = m(td)
    # reference, Algorithm 3 by hand with the documented draw order
    torch.manual_seed(7)
    w = torch.randn(n, 1)
    u = torch.rand(n)
    uniform = -2.0 + 4.0 * torch.rand(n, 1)
    start = torch.where(is_init, torch.zeros_like(prev), prev)
    noise = start + theta * (mu - start) * dt + sigma * math.sqrt(dt) * w
    expected = torch.where((u < eps).unsqueeze(-1), uniform, (action + noise).clamp(-2, 2))
    torch.testing.assert_close(out["_ou_prev_noise"], noise)
    torch.testing.assert_close(out["action"], expected)
    assert 0 < (u < eps).sum() < n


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
def test_non_random_modes_pass_through_and_draw_nothing(etype):
    m = MixedExploration(SPEC, eps_init=0.2)
    td = _td(64, action=0.7, is_init=True)
    rng = torch.get_rng_state()
    with set_exploration_type(etype):
        out = m(td.clone())
    assert (out["action"] == 0.7).all()
    assert set(out.keys()) == set(td.keys())
    assert torch.equal(torch.get_rng_state(), rng)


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


def test_state_round_trip():
    m1 = MixedExploration(SPEC, eps_init=0.5)
    td = _run_and_keep(m1, 5)
    buf = io.BytesIO()
    torch.save(m1.state_dict(), buf)
    buf.seek(0)
    m2 = MixedExploration(SPEC, eps_init=0.5)
    m2.load_state_dict(torch.load(buf, weights_only=True))
    assert m2.eps.item() == m1.eps.item() and m2.frames.item() == m1.frames.item() == 20
    rng = torch.get_rng_state()
    a1 = _run(m1, 6, td.clone())
    torch.set_rng_state(rng)  # the OU state travels in td, the randomness is torch's
    a2 = _run(m2, 6, td.clone())
    for x, y in zip(a1, a2):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert m2.eps.item() == m1.eps.item()


def _run_and_keep(m: MixedExploration, steps: int) -> TensorDict:
    td = _td(8, is_init=True)
    with set_exploration_type(RANDOM):
        for _ in range(steps):
            td = m(td)
            td["is_init"] = torch.zeros_like(td["is_init"])
            m.step(4)
    return td


# ---------------------------------------------------------------- white Gaussian noise
def test_gaussian_noise_is_white_with_the_given_std_and_projected():
    n = 20_000
    torch.manual_seed(7)
    m = MixedExploration(SPEC, eps_init=0.0, noise="gaussian", gaussian_sigma=0.1)
    with set_exploration_type(RANDOM):
        first = m(_td(n, action=0.0, is_init=True))["action"].clone()
        second = m(_td(n, action=0.0, is_init=False))["action"].clone()
        edge = m(_td(n, action=2.0, is_init=False))["action"]  # at the bound of [-2, 2]
    for a in (first, second):
        assert a.std().item() == pytest.approx(0.1, rel=0.05)
        assert a.mean().item() == pytest.approx(0.0, abs=0.005)
    # white: consecutive calls are uncorrelated (OU with theta = 0.15 would give ~0.86)
    corr = torch.corrcoef(torch.stack((first.flatten(), second.flatten())))[0, 1].item()
    assert abs(corr) < 0.05
    assert (edge <= 2.0).all() and (edge < 2.0).float().mean().item() == pytest.approx(0.5, abs=0.02)


def test_gaussian_choice_reaches_the_module_from_config():
    from uav_torchrl.pipeline.agent import _exploration
    from uav_torchrl.pipeline.run import resolve_config
    from uav_torchrl.pipeline.schema import Algorithm

    cfg = resolve_config({"algo": {"exploration_noise": "gaussian"},
                          "exploration": {"gaussian_sigma": 0.25}})
    m = _exploration(cfg, Algorithm.ddpg, Bounded(-1.0, 1.0, shape=(2,)), device="cpu")
    assert m.noise == "gaussian" and float(m.ou.sigma) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="noise must be 'ou' or 'gaussian', got 'pink'"):
        MixedExploration(SPEC, noise="pink")
