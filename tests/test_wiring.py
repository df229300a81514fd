"""Wiring of the training pipeline, checked by what a short run does.

Each test names a behaviour the paper (or the algorithm) requires and that an outside
review once broke while the rest of the suite stayed green:

* the replay buffer stores the clean ``s_t`` and ``s_{t+1}`` (Algorithm 4), not the
  attacked observations;
* the attack switches on at episode ``A`` (``attack.attack_point``, 1-based) and is off
  before it and in the exploiting stage;
* TD3's actor moves once every ``algo.policy_delay`` critic updates;
* the DQN attack scores its candidates with the *target* Q-network;
* SAC learns its temperature alpha;
* D_f, the distance of the threat ahead, enters the reward.

They watch the boundaries every implementation has -- the world's ``_step``/``_reset``,
the first ``nn.Linear`` of each network, ``optimizer.step()``, TorchRL's loss classes (see
``tests/_spies.py``) -- rather than the pipeline's internals, so refactors of the
pipeline keep them meaningful. Each run is a few seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from _configs import BATCH, compose_config, fast_overrides
from _spies import OBS_DIM, EnvTrace, InEnv, LinearInputs, ParamMoves, capture_losses, row_keys
from torchrl.objectives import DQNLoss, SACLoss, TD3Loss

from uav_torchrl.envs import Outcome, Scenario, UAVWorldEnv
from uav_torchrl.pipeline import train

#: 3 learning + 2 exploiting episodes of at most 40 steps, learning from the BATCH-th transition.
FAST = fast_overrides(max_steps=40, learning_episodes=3, checkpoint_every=5)


def _cfg(tmp_path: Path, name: str, *overrides: str):
    return compose_config(f"+experiment={name}", *FAST, f"output_dir={tmp_path}", *overrides)


# -- Robust-DDPG: what the buffer holds, when the attack is on --------------------------------
ATTACK_POINT = 2


@pytest.fixture(scope="module")
def robust_run(tmp_path_factory):
    """One traced Robust-DDPG run (attack from episode 2): env steps and network inputs."""
    with pytest.MonkeyPatch.context() as mp:
        trace = EnvTrace().install(mp)
        with LinearInputs((OBS_DIM, OBS_DIM + 2), trace, InEnv().install(mp)) as nets:
            train(_cfg(tmp_path_factory.mktemp("robust") / "run", "robust_ddpg",
                       f"attack.attack_point={ATTACK_POINT}"))
    return trace, nets


def test_critic_learns_from_clean_observations_only(robust_run):
    """The critic -- in the loss (s_t and s_{t+1} from the buffer) as in the attack -- is only
    ever evaluated on observations the world really showed, while the actor was shown
    attacked ones. Storing attacked observations would feed them to the critic's loss."""
    trace, nets = robust_run
    critic_rows = [c.x[:, :OBS_DIM] for c in nets.calls if c.width == OBS_DIM + 2]
    loss_rows = [x for x in critic_rows if x.shape[0] == BATCH]
    assert len(loss_rows) > 20, "the run made (almost) no updates: the test checks nothing"
    seen = set().union(*(row_keys(x) for x in critic_rows))
    assert seen <= trace.clean, f"{len(seen - trace.clean)} critic inputs are not true observations"
    actor_rows = set().union(*(row_keys(c.x) for c in nets.calls if c.width == OBS_DIM))
    assert actor_rows - trace.clean, "the attack never showed the actor a perturbed observation"


def test_attack_is_on_from_episode_A_until_the_exploiting_stage(robust_run):
    """The attack *runs* on a step's observation when the actor is evaluated inside the env
    (the attack's candidates) while that observation is produced; the policy *acts* on an
    attacked observation when what it read is not a true one. In episodes A.. of the
    learning stage the attack runs on every observation, the first one included (it comes
    from the reset that starts the episode), and the policy mostly acts on a perturbed one
    (Algorithm 2 keeps s when no candidate lowers Q'). Before A and in the exploiting
    stage the attack never runs."""
    trace, nets = robust_run
    n_steps = len(trace.steps)
    policy = nets.policy_inputs()
    assert sorted(policy) == list(range(n_steps))
    acted = [bool(row_keys(policy[n]) - trace.clean) for n in range(n_steps)]
    ran = [False] * n_steps
    for c in nets.calls:
        if c.width != OBS_DIM or c.kind is None or c.steps >= n_steps:
            continue
        # in "_step", the observation after step c.steps - 1; it is the one read before
        # step c.steps unless that step ended an episode (then the reset's follows)
        if c.kind == "_reset" or not bool(trace.steps[c.steps - 1].out["done"].any()):
            ran[c.steps] = True
    by_episode: dict[int, list[int]] = {}
    for n, step in enumerate(trace.steps):
        by_episode.setdefault(step.episode, []).append(n)
    assert sorted(by_episode)[:5] == [1, 2, 3, 4, 5]
    for episode, steps in sorted(by_episode.items()):
        if episode > 5:
            continue
        if ATTACK_POINT <= episode <= 3:  # learning stage, attack on
            assert all(ran[n] for n in steps), f"episode {episode}: attack off at some step"
            assert sum(acted[n] for n in steps) >= 0.5 * len(steps)
        else:
            assert not any(ran[n] or acted[n] for n in steps), \
                f"episode {episode}: attacked although the attack is off"


# -- TD3: delayed policy update -------------------------------------------------------------
def test_td3_actor_moves_once_every_policy_delay_critic_updates(tmp_path, monkeypatch):
    losses = capture_losses(monkeypatch, TD3Loss)

    def groups():
        if not losses:
            return {}
        loss = losses[-1]
        return {"actor": list(loss.actor_network_params.values(True, True)),
                "critic": list(loss.qvalue_network_params.values(True, True))}

    with ParamMoves(groups) as moves:
        train(_cfg(tmp_path / "run", "td3", "algo.policy_delay=3"))
    assert len(losses) == 1
    critic, actor = moves.moves["critic"], moves.moves.get("actor", 0)
    assert critic > 30
    assert actor == critic // 3


# -- DQN: the attack's critic is the target Q-network ----------------------------------------
def test_dqn_attack_scores_candidates_with_the_target_q_network(tmp_path, monkeypatch):
    """Inside the env's step and reset (where the attack runs; the policy and the learner run
    outside) the Q-network is evaluated with its target weights -- Q'(s, .) -- for every
    attacked observation, besides the online greedy choices mu(s_i) of the candidates."""
    losses = capture_losses(monkeypatch, DQNLoss)
    trace = EnvTrace().install(monkeypatch)
    in_env = InEnv().install(monkeypatch)
    used: list[tuple[int, str]] = []  # (step whose observation is attacked, which weights)

    def first_weight(params):
        (w,) = [v for v in params.flatten_keys().values() if tuple(v.shape) == (100, OBS_DIM)]
        return w.detach()

    def hook(module, args):
        if not (losses and in_env.kind and isinstance(module, torch.nn.Linear)
                and module.in_features == OBS_DIM):
            return
        online = first_weight(losses[-1].value_network_params)
        target = first_weight(losses[-1].target_value_network_params)
        if torch.equal(online, target):
            return  # undecidable before the first update
        w = module.weight.detach()
        step = len(trace.steps) - (in_env.kind == "_step")
        used.append((step, "target" if torch.equal(w, target)
                     else "online" if torch.equal(w, online) else "other"))

    handle = torch.nn.modules.module.register_module_forward_pre_hook(hook)
    try:
        train(_cfg(tmp_path / "run", "dqn", "tricks.adversarial_attack=true",
                   "attack.attack_point=1"))
    finally:
        handle.remove()
    learning_steps = {n for n, s in enumerate(trace.steps) if s.episode <= 3}
    during_attack = [(n, w) for n, w in used if n in learning_steps]
    attacked_steps = {n for n, _ in during_attack}
    assert len(attacked_steps) > 20, "too few attacked steps after the first update"
    assert {w for _, w in during_attack} <= {"online", "target"}
    assert {n for n, w in during_attack if w == "target"} == attacked_steps, \
        "some attacked steps were scored without Q'"
    late = {n for n, _ in used if n not in learning_steps}
    assert not late, f"attack in the exploiting stage at steps {sorted(late)}"


# -- SAC: learned temperature ---------------------------------------------------------------
def test_sac_learns_its_temperature(tmp_path, monkeypatch):
    losses = capture_losses(monkeypatch, SACLoss)
    train(_cfg(tmp_path / "run", "sac", "algo.alpha_init=1.0"))
    assert len(losses) == 1
    log_alpha = float(losses[0].log_alpha.detach())
    assert log_alpha != pytest.approx(0.0, abs=1e-3), "alpha never moved from alpha_init = 1"


# -- reward: D_f --------------------------------------------------------------------------------
def test_threat_ahead_costs_mu4_times_its_closeness():
    """Two worlds flown identically, one with a threat straight ahead: their rewards differ
    by mu_4 * v / v_max * (D_f / D_s - 1), D_f computed here from the geometry."""
    out = {}
    for name, threats in (("open", []), ("ahead", [[0.0, 30.0]])):
        scenario = Scenario(threat_centers=threats, threat_radii=[5.0] * len(threats),
                            start=[0.0, 0.0], target=[0.0, 150.0], start_heading=math.pi / 2)
        env = UAVWorldEnv(batch_size=1, seed=0, scenario=scenario)
        td = env.reset().set("action", torch.tensor([[0.3, 0.0]]))
        out[name] = env.step(td)["next"]
        assert out[name]["outcome"].item() == Outcome.RUNNING
    c = env.config
    x, y = out["ahead"]["position"][0].double().tolist()
    psi = out["ahead"]["heading"].item()
    half, front = math.radians(c.sensor_half_angle_deg), math.radians(c.front_half_angle_deg)
    d_f = c.sensor_range
    for k in range(c.num_rays):
        theta = psi - half + 2 * half * k / (c.num_rays - 1)
        if abs(theta - psi) > front + 1e-9:
            continue
        # |(x, y) + t u - (0, 30)| = 5 for the unit ray u: the nearer root
        wx, wy = 0.0 - x, 30.0 - y
        b = wx * math.cos(theta) + wy * math.sin(theta)
        disc = b * b - (wx * wx + wy * wy - 25.0)
        if disc >= 0 and b > 0:
            d_f = min(d_f, b - math.sqrt(disc))
    assert d_f < 30.0
    v = out["ahead"]["speed"].item()
    expected = c.reward_weights[3] * v / c.v_max * (d_f / c.sensor_range - 1)
    diff = out["ahead"]["reward"].item() - out["open"]["reward"].item()
    assert diff == pytest.approx(expected, rel=1e-4, abs=1e-6)
