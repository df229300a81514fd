"""The compiled update (``Update(compile=True)``, ``algo.compile_update``) against the eager one."""
from __future__ import annotations

import logging

import pytest
import torch

from tests.test_update import BATCH, KEYS, N_ROWS, TAU, adam, agent_for, all_tensors, transitions
from uav_torchrl import compiler
from uav_torchrl.trainers import TransitionReplay, Update
from uav_torchrl.trainers import objectives as objectives_module


@pytest.fixture
def compile_on(monkeypatch):
    """Let torch.compile run (conftest turns it off for the other tests)."""
    monkeypatch.delenv("UAV_TORCHRL_COMPILE", raising=False)
    compiler._compiler_check.cache_clear()
    yield
    compiler._compiler_check.cache_clear()


def run_updates(algo: str, compile: bool, n: int = 30, penalty: float = 0.0):
    agent, _ = agent_for(algo)
    replay = TransitionReplay(N_ROWS, keys=KEYS, generator=torch.Generator().manual_seed(7))
    replay.extend(transitions(N_ROWS))
    update = Update.for_loss(agent.loss, adam(agent, fused=True), source=replay, batch_size=BATCH,
                             tau=TAU, policy_delay=2 if algo == "td3" else 1,
                             actor_logit_penalty=penalty, compile=compile)
    torch.manual_seed(123)  # TD3's smoothing noise
    metrics = update.run(n)
    return update, all_tensors(agent.loss), metrics, torch.get_rng_state()


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["ddpg", "td3", "sac"])
def test_compiled_update_equals_eager_within_float32_rounding(algo, compile_on):
    """Inductor reorders float32 arithmetic, so the compiled loss is not bit-identical: the
    documented tolerance is 1e-5 absolute / relative on every parameter and target after 30
    updates (lr 1e-3: a wrong gradient moves weights by ~1e-3). TD3's smoothing noise is drawn
    outside the compiled graph, and so are SAC's two action draws, so the global RNG stream is
    the eager one."""
    if not compiler.compiler_available("cpu"):
        pytest.skip("no compiler")
    penalty = 0.0 if algo == "sac" else 0.01  # the pre-tanh penalty is DDPG / TD3 only
    eager, a, ma, rng_a = run_updates(algo, compile=False, penalty=penalty)
    compiled, b, mb, rng_b = run_updates(algo, compile=True, penalty=penalty)
    assert compiled.compiled and not eager.compiled
    assert torch.equal(rng_a, rng_b)
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-5, msg=k)
    for k in ma:
        torch.testing.assert_close(mb[k], ma[k], rtol=1e-4, atol=1e-6, msg=k)


def test_compile_is_off_without_a_compiler():
    """UAV_TORCHRL_COMPILE=0 (conftest): the update runs eagerly, bit for bit the eager one."""
    update, a, _, _ = run_updates("ddpg", compile=True, n=5)
    _, b, _, _ = run_updates("ddpg", compile=False, n=5)
    assert not update.compiled
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_a_failing_compiler_falls_back_to_eager(compile_on, monkeypatch, caplog):
    """A compiler error on the first call logs a warning; the updates are then the eager ones."""
    def broken(fn, **kwargs):
        def call(*args):
            raise RuntimeError("no inductor here")
        return call

    monkeypatch.setattr(objectives_module.torch, "compile", broken)
    with caplog.at_level(logging.WARNING, logger=objectives_module.__name__):
        update, a, _, _ = run_updates("td3", compile=True, n=6)
    assert "torch.compile of the TD3Objective failed" in caplog.text
    assert not update.compiled
    monkeypatch.undo()
    _, b, _, _ = run_updates("td3", compile=False, n=6)
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_pipeline_passes_compile_update_to_the_update(compile_on, monkeypatch):
    """``algo.compile_update`` reaches the pipeline's update (torch.compile stubbed: no compile)."""
    from uav_torchrl.pipeline.config import resolve_config
    from uav_torchrl.pipeline.factories import make_pipeline

    calls = []
    monkeypatch.setattr(objectives_module.torch, "compile",
                        lambda fn, **kw: calls.append(fn) or fn)
    for flag in (True, False):
        cfg = resolve_config({"algo": {"name": "td3", "compile_update": flag},
                              "env": {"world": {"compile_step": False}}})
        p = make_pipeline(cfg)
        p.collector.shutdown()
        assert p.learner.update.compiled is flag
    assert len(calls) == 1
