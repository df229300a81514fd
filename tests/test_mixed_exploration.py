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
    from uav_torchrl.pipeline.agent import make_exploration
    from uav_torchrl.pipeline.config import resolve_config
    from uav_torchrl.pipeline.schema import Algorithm

    cfg = resolve_config({"algo": {"exploration_noise": "gaussian"},
                          "exploration": {"gaussian_sigma": 0.25}})
    m = make_exploration(cfg, Algorithm.ddpg, Bounded(-1.0, 1.0, shape=(2,)), device="cpu")
    assert m.noise == "gaussian" and float(m.ou.sigma) == pytest.approx(0.25)
    with pytest.raises(ValueError, match="noise must be 'ou' or 'gaussian', got 'pink'"):
        MixedExploration(SPEC, noise="pink")


# ------------------------------------------------- arguments, defaults, keys, buffers
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(eps_min=-0.1), "eps_min must be in \\[0, 1\\], got -0.1"),
        (dict(eps_min=1.5), "eps_min must be in \\[0, 1\\], got 1.5"),
        (dict(eps_grad=-0.2), "eps_grad must be >= 0, got -0.2"),
        (dict(ou_theta=-0.5), "ou_theta must be >= 0, got -0.5"),
        (dict(gaussian_sigma=-0.3), "gaussian_sigma must be >= 0, got -0.3"),
    ],
)
def test_bad_arguments_name_the_parameter_and_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MixedExploration(SPEC, **kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [dict(eps_init=1.0), dict(eps_min=1.0), dict(eps_min=0.0), dict(eps_lr=0.0),
     dict(eps_grad=0.0), dict(ou_theta=0.0), dict(ou_sigma=0.0),
     dict(noise="gaussian", gaussian_sigma=0.0)],
)
def test_boundary_arguments_are_accepted(kwargs):
    MixedExploration(SPEC, **kwargs)


@pytest.mark.parametrize("kwargs", [dict(eps_lr=0.0), dict(eps_grad=0.0)])
def test_zero_slope_keeps_eps_constant(kwargs):
    m = MixedExploration(SPEC, eps_init=0.3, **kwargs)
    m.step(10_000)
    assert m.eps.item() == pytest.approx(0.3) and m.frames.item() == 10_000


def test_eps_init_one_is_always_uniform():
    m = MixedExploration(SPEC, eps_init=1.0, eps_min=1.0)
    m.step(100)
    assert m.eps.item() == 1.0
    with set_exploration_type(RANDOM):
        out = m(_td(256, action=0.7, is_init=True))
    assert (out["action"] != 0.7).all()


def test_unbounded_spec_error_names_the_accepted_specs():
    msg = ("MixedExploration needs a Bounded, Categorical or OneHot action spec to draw "
           "uniform actions, got UnboundedContinuous")
    with pytest.raises(ValueError, match=f"^{msg}$"):
        MixedExploration(Unbounded((1,)))


def test_composite_spec_is_projected_on_the_action_key():
    from torchrl.data import Composite

    m = MixedExploration(Composite(action=SPEC), eps_init=0.0, ou_sigma=5.0)
    assert m.action_spec == SPEC
    with set_exploration_type(RANDOM):
        out = m(_td(1000, action=1.9, is_init=True))
    assert SPEC.is_in(out["action"]) and out["action"].max().item() == pytest.approx(2.0)


def test_step_rejects_bools_and_fractions():
    m = MixedExploration(SPEC)
    for bad in (True, 2.5):
        with pytest.raises(ValueError, match=f"frames must be a non-negative integer, got {bad}"):
            m.step(bad)
    assert m.frames.item() == 0
    m.step(3.0)  # an integral float is a frame count
    assert m.frames.item() == 3


def test_step_default_is_one_frame_and_eps_at_is_pure():
    m = MixedExploration(SPEC)
    m.step()
    assert m.frames.item() == 1
    assert m.eps.item() == pytest.approx(0.5 - 4e-5, rel=1e-6)
    m.egreedy.step()
    assert m.frames.item() == 2
    for k in (0, 1, 5_000, 12_498, 20_000):
        assert m.eps_at(k).item() == pytest.approx(max(0.5 - k * 4e-5, 1e-4), rel=1e-6)
    assert m.eps_at(torch.tensor(100)).item() == pytest.approx(0.5 - 100 * 4e-5, rel=1e-6)
    assert m.frames.item() == 2  # eps_at changes nothing
    assert m.eps.item() == pytest.approx(0.5 - 2 * 4e-5, rel=1e-6)


def test_default_hyperparameters_are_the_papers():
    m = MixedExploration(SPEC)
    assert (m.eps_init, m.eps_min, m.eps_lr, m.eps_grad) == (0.5, 1e-4, 1e-4, 0.4)
    assert m.eps_decay == pytest.approx(4e-5)
    assert "eps_min=0.0001" in repr(m) and "eps_init=0.5" in repr(m)
    # OU defaults theta = 0.15, dt = 1 (sigma = 0 here: deterministic, mu = 1)
    m = MixedExploration(SPEC, eps_init=0.0, ou_mu=1.0, ou_sigma=0.0)
    with set_exploration_type(RANDOM):
        td = m(_td(3, is_init=True))
        torch.testing.assert_close(td["action"], torch.full((3, 1), 0.15))
        td["action"] = torch.zeros(3, 1)
        td["is_init"] = torch.zeros(3, 1, dtype=torch.bool)
        td = m(td)
    torch.testing.assert_close(td["action"], torch.full((3, 1), 0.15 + 0.15 * 0.85))
    assert float(MixedExploration(SPEC, noise="gaussian").ou.sigma) == pytest.approx(0.1)


def test_noise_scale_is_not_annealed_by_the_wrapped_modules():
    """The OU / Gaussian noise scale is fixed: only eps anneals, even if the TorchRL module
    inside is stepped (as TorchRL's own annealing hooks do with exploration modules)."""
    g = MixedExploration(SPEC, noise="gaussian", gaussian_sigma=0.25)
    g.ou.step(50)
    assert float(g.ou.sigma) == pytest.approx(0.25)
    o = MixedExploration(SPEC)
    o.ou.step(50)
    assert float(o.ou.eps) == 1.0


def test_keys_for_ou_gaussian_and_plain_egreedy():
    assert MixedExploration(SPEC).in_keys == ["_ou_prev_noise", "_ou_steps", "action", "is_init"]
    assert MixedExploration(SPEC).out_keys == ["_ou_prev_noise", "_ou_steps", "action"]
    for kw in (dict(noise="gaussian"), dict(ou_enabled=False)):
        m = MixedExploration(SPEC, **kw)
        assert m.in_keys == m.out_keys == ["action"]


def test_nested_action_key_and_custom_is_init_key():
    from torchrl.data import Composite

    key, start = ("agents", "act"), "start"
    spec = Composite(agents=Composite(act=SPEC))
    m = MixedExploration(spec, action_key=key, is_init_key=start, eps_init=0.0,
                         ou_mu=1.0, ou_theta=0.5, ou_sigma=0.0)
    assert m.in_keys == [key, "_ou_prev_noise", "_ou_steps", start]
    assert m.out_keys == [key, "_ou_prev_noise", "_ou_steps"]
    td = TensorDict({key: torch.zeros(4, 1), start: torch.ones(4, 1, dtype=torch.bool)},
                    batch_size=[4])
    with set_exploration_type(RANDOM):
        td = m(td)
        torch.testing.assert_close(td[key], torch.full((4, 1), 0.5))
        td[key] = torch.zeros(4, 1)
        td[start] = torch.tensor([[True], [False], [True], [False]])  # per-world restart
        td = m(td)
    torch.testing.assert_close(td[key].squeeze(-1), torch.tensor([0.5, 0.75, 0.5, 0.75]))
    # the Gaussian and the eps-greedy branch write the same nested key
    for kw in (dict(noise="gaussian", eps_init=0.0), dict(ou_enabled=False, eps_init=1.0)):
        m = MixedExploration(spec, action_key=key, **kw)
        assert m.in_keys == m.out_keys == [key]
        td = TensorDict({key: torch.full((64, 1), 0.7)}, batch_size=[64])
        with set_exploration_type(RANDOM):
            out = m(td)
        assert (out[key] != 0.7).all() and SPEC.is_in(out[key])
        assert set(out.keys(True, True)) == {key}


@pytest.mark.parametrize("kw", [dict(ou_enabled=False), dict(noise="gaussian")])
def test_buffers_live_on_the_given_device_and_are_in_state_dict(kw):
    # "meta" stands for an accelerator on this CPU-only machine (TorchRL's OU module cannot be
    # built on it: it reads eps on the host)
    m = MixedExploration(SPEC, device="meta", **kw)
    state = m.state_dict()
    assert {"_low", "_high", "egreedy.eps", "egreedy.frames"} <= set(state)
    assert all(t.device.type == "meta" for t in state.values())
    assert state["egreedy.frames"].dtype == torch.int64
    assert m.eps_at(3).device.type == "meta"
    m.step(3)
    assert m.frames.dtype == torch.int64 and m.frames.device.type == "meta"


def test_frames_is_an_int64_buffer_in_state_dict():
    m = MixedExploration(SPEC)
    m.step(12_345)
    assert m.frames.dtype == torch.int64
    assert m.state_dict()["egreedy.frames"].item() == 12_345


def test_paper_egreedy_module_alone():
    from uav_torchrl.modules.mixed_exploration import PaperEGreedyModule

    with pytest.raises(ValueError, match="eps_decay must be >= 0, got -1"):
        PaperEGreedyModule(SPEC, 0.5, 0.1, -1)
    m = PaperEGreedyModule(SPEC, 1.0, 1.0, 0.0)  # eps_decay = 0 is allowed: constant eps
    assert m.in_keys == ["action"]
    m.step(7)
    assert m.eps.item() == 1.0 and m.frames.item() == 7
    with set_exploration_type(RANDOM):
        out = m(_td(64, action=0.7))
    assert (out["action"] != 0.7).all()
    m = PaperEGreedyModule(SPEC, 0.5, 0.1, 0.01)
    m.step()
    assert m.frames.item() == 1 and m.eps.item() == pytest.approx(0.49)
