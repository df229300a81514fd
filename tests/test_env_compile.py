"""The compiled step path (``compile_step``) against the eager one, and its fall-back."""

import logging

import pytest
import torch

from uav_torchrl import compiler
from uav_torchrl.envs import UAVWorldEnv, maybe_compiled, uav_world


def _fly(env, steps=40, seed=0):
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    outs = []
    for _ in range(steps):
        a = torch.rand(env.num_worlds, 2, generator=gen) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0])
        out, td = env.step_and_maybe_reset(td.set("action", a))
        outs.append(out["next"].clone())
    return torch.stack(outs, 1)


@pytest.fixture
def compile_on(monkeypatch):
    """Let UAVWorldEnv compile (conftest turns it off for the other tests)."""
    monkeypatch.delenv("UAV_TORCHRL_COMPILE", raising=False)
    compiler._compiler_check.cache_clear()
    maybe_compiled.compiled_once.cache_clear()
    yield
    compiler._compiler_check.cache_clear()
    maybe_compiled.compiled_once.cache_clear()


@pytest.mark.slow
@pytest.mark.parametrize("history", [1, 3])
def test_compiled_step_equals_eager_within_float32_rounding(compile_on, history):
    """Inductor reorders float32 arithmetic (fused multiply-adds, vectorised sin/cos), so the
    compiled path is not bit-identical: the documented tolerance is 1e-4 relative / 1e-3
    absolute per entry over 40 steps, with identical outcomes and resets (also with stacked
    observation frames, whose history travels in the state)."""
    if not compiler.compiler_available("cpu"):
        pytest.skip("no compiler")
    kw = dict(batch_size=8, seed=5, num_threats=12, max_steps=25, sigma_xdot=2.0,
              sigma_psidot_deg=3.0, check_actions=False, output_reward_terms=True,
              output_front_distance=True, output_threats=True, observation_history=history)
    eager = UAVWorldEnv(compile_step=False, **kw)
    compiled = UAVWorldEnv(compile_step=True, **kw)
    a, b = _fly(eager), _fly(compiled)
    assert compiled.compiled and not eager.compiled
    assert a["done"].any()  # auto-resets happened inside the compared window
    for key in a.keys(True, True):
        if a[key].is_floating_point():
            torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-3, msg=str(key))
        else:
            assert torch.equal(b[key], a[key]), key
    # envs of the same shapes and config share the compiled code: many of them neither
    # recompile nor exhaust dynamo's per-function cache (which would fall back to eager)
    for seed in range(10):
        env = UAVWorldEnv(compile_step=True, **{**kw, "seed": seed})
        _fly(env, steps=2)
        assert env.compiled, seed


def test_env_variable_turns_compilation_off(monkeypatch):
    monkeypatch.setenv("UAV_TORCHRL_COMPILE", "0")
    compiler._compiler_check.cache_clear()
    try:
        assert not compiler.compiler_available("cpu")
        assert not UAVWorldEnv(batch_size=2, seed=0, compile_step=True).compiled
    finally:
        compiler._compiler_check.cache_clear()


def test_failing_compiler_falls_back_to_eager_with_a_warning(compile_on, monkeypatch, caplog):
    monkeypatch.setattr(uav_world, "compiler_available", lambda *a, **k: True)

    tried = []
    # the log keeps the first line, and at most 200 characters of it
    long = "inductor: no working C++ toolchain " + "x" * 300
    why = {"place_worlds": long + "\nsecond line", "reset_worlds": "short\nsecond line",
           "step_and_reset_worlds": "", "step_worlds": "one line"}

    def broken_compile(fn, **kwargs):
        def run(*args, **kwargs):
            tried.append(fn.__name__)
            raise RuntimeError(why[fn.__name__])
        return run

    monkeypatch.setattr(torch, "compile", broken_compile)
    env = UAVWorldEnv(batch_size=3, seed=1, compile_step=True)
    assert env.compiled
    with caplog.at_level(logging.WARNING, logger="uav_torchrl.compiler"):
        got = _fly(env, steps=5)
        td = env.reset()
        for _ in range(2):  # the plain step has its own compiled function
            td = env.step(td.set("action", torch.zeros(3, 2)))["next"]
    assert not env.compiled
    # each pure function tried once (the pool's first draw when the env is built, the first
    # reset, the first step with auto-reset, the first plain step), eager after that
    assert tried == ["place_worlds", "reset_worlds", "step_and_reset_worlds", "step_worlds"]
    assert [r.getMessage() for r in caplog.records] == [
        f"UAVWorldEnv: torch.compile of the {name} failed (RuntimeError: {first}); running eagerly"
        for name, first in (("deployment", long[:200]), ("reset", "short"),
                            ("step with auto-reset", ""), ("step", "one line"))]
    ref = _fly(UAVWorldEnv(batch_size=3, seed=1, compile_step=False), steps=5)
    assert (got == ref).all()


def test_compiler_available_asks_about_the_device_and_says_why_not_once(monkeypatch, caplog):
    """``warn=True`` logs the reason once per reason, except for the env variable's own switch."""
    reasons = {"cpu": None, "cuda": "triton is not installed", "meta": "UAV_TORCHRL_COMPILE=0"}
    asked = []

    def check(device_type):
        asked.append(device_type)
        return reasons[device_type]

    monkeypatch.setattr(compiler, "_compiler_check", check)
    compiler._warn_once.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="uav_torchrl.compiler"):
            assert compiler.compiler_available() is True
            assert compiler.compiler_available("cuda") is False
            assert caplog.records == []  # no warn: silent
            assert compiler.compiler_available(torch.device("cuda", 0), warn=True) is False
            assert compiler.compiler_available("cuda", warn=True) is False
            assert compiler.compiler_available("meta", warn=True) is False
            assert compiler.compiler_available("cpu", warn=True) is True
    finally:
        compiler._warn_once.cache_clear()
    assert asked == ["cpu", "cuda", "cuda", "cuda", "meta", "cpu"]
    assert [r.getMessage() for r in caplog.records] == [
        "UAVWorldEnv: torch.compile is off (triton is not installed); stepping eagerly"]


def test_a_working_compiler_keeps_the_compiled_path_with_the_static_arguments(compile_on, monkeypatch):
    """A stand-in compiler that returns the function itself: every compiled call must get the
    config's static arguments, or it would fail and fall back to eager."""
    monkeypatch.setattr(uav_world, "compiler_available", lambda *a, **k: True)
    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: fn)
    env = UAVWorldEnv(batch_size=3, seed=1, compile_step=True)
    got = _fly(env, steps=5)
    td = env.reset()
    env.step(td.set("action", torch.zeros(3, 2)))
    assert env.compiled and all(f.compiled for f in (env._step_fn, env._reset_fn, env._step_reset_fn,
                                                      env._place_fn))
    ref = _fly(UAVWorldEnv(batch_size=3, seed=1, compile_step=False), steps=5)
    assert (got == ref).all()


def test_an_env_asked_to_compile_without_a_compiler_says_why_and_steps_eagerly(monkeypatch, caplog):
    monkeypatch.setattr(compiler, "_compiler_check", lambda device_type: "no C++ compiler on PATH")
    compiler._warn_once.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="uav_torchrl.compiler"):
            env = UAVWorldEnv(batch_size=2, seed=0, compile_step=True)
    finally:
        compiler._warn_once.cache_clear()
    assert not env.compiled
    assert caplog.messages == ["UAVWorldEnv: torch.compile is off (no C++ compiler on PATH); stepping eagerly"]
