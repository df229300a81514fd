"""`algo.actor_logit_penalty`: lambda * mean(u^2) of the actor's pre-tanh output in the actor loss."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from tests.test_update import agent_for, transitions
from uav_torchrl.pipeline.config import resolve_config
from uav_torchrl.trainers import make_objective

LAMBDA = 0.3


@pytest.mark.parametrize("algo", ["ddpg", "td3"])
def test_actor_loss_adds_the_pre_tanh_penalty(algo):
    agent, _ = agent_for(algo)
    batch = transitions(64)
    plain = make_objective(agent.loss)
    penalised = make_objective(agent.loss, actor_logit_penalty=LAMBDA)
    torch.manual_seed(0)  # TD3's target smoothing noise: the same draws for both
    _, out0 = plain(batch)
    torch.manual_seed(0)
    total, out1 = penalised(batch)
    # independent oracle: the TorchRL modules themselves on a TensorDict
    with torch.no_grad():
        td = agent.actor(TensorDict({"observation": batch["observation"]}, [64]))
    penalty = LAMBDA * td["action_logits"].pow(2).mean()
    assert float(out1["loss_actor"]) == pytest.approx(float(out0["loss_actor"] + penalty), rel=1e-5)
    critic_key = "loss_value" if algo == "ddpg" else "loss_qvalue"
    assert float(out1[critic_key]) == pytest.approx(float(out0[critic_key]), rel=1e-6)


def test_penalty_gradient_pulls_saturated_logits_back():
    agent, _ = agent_for("ddpg")
    batch = transitions(64)
    objective = make_objective(agent.loss, actor_logit_penalty=LAMBDA)
    last = [m for m in agent.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias.fill_(6.0)  # tanh(6): saturated, the critic's gradient through it ~1e-5
    total, _ = objective(batch)
    total.backward()
    # d/d bias of lambda * mean(u^2) = 2 lambda mean(u) > 0 per output: descent lowers the bias
    assert bool((last.bias.grad > 0.5 * 2 * LAMBDA * 6.0 / 2).all()), last.bias.grad


def test_penalty_needs_a_ddpg_or_td3_objective_and_a_valid_value():
    agent, _ = agent_for("sac")
    with pytest.raises(ValueError, match="actor_logit_penalty=0.1 is supported by the DDPG / TD3"):
        make_objective(agent.loss, actor_logit_penalty=0.1)
    ddpg, _ = agent_for("ddpg")
    with pytest.raises(ValueError, match="actor_logit_penalty=-1.0"):
        make_objective(ddpg.loss, actor_logit_penalty=-1.0)
    with pytest.raises(ValueError, match="algo.actor_logit_penalty"):
        resolve_config({"algo": {"actor_logit_penalty": -0.5}})
