"""Is a deterministic actor stuck at an action bound? A saturation report from a checkpoint.

``python -m uav_torchrl.analysis.diagnostics RUN_DIR [--samples 4096]`` rebuilds the run's
agent from ``RUN_DIR/config.yaml``, loads ``checkpoints/last.pt``, draws states from its replay
buffer and prints, per action channel: the share of pre-tanh actor outputs ``|u| > 3`` (where
``tanh`` passes less than 1 % of the critic's gradient), quantiles of the actor's action, and the
mean and sign of the critic's gradient ``dQ/da`` at that action. A channel saturated at a bound
while ``dQ/da`` points away from it is the trap in which the actor cannot follow its critic
(docs/modelling-choices.md: the speed channel at a_v = 1, i.e. stopping).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from uav_torchrl.pipeline.config import resolve_config
from uav_torchrl.pipeline.factories import make_pipeline
from uav_torchrl.pipeline.replay_files import REPLAY_DIR, ReplayFiles
from uav_torchrl.pipeline.safe_files import load_file

__all__ = ["saturation_report", "main"]


def saturation_report(run_dir: str | Path, *, samples: int = 4096) -> dict[str, list[float]]:
    """Per-channel saturation figures of the DDPG / TD3 actor of the run's last checkpoint."""
    run_dir = Path(run_dir)
    cfg = resolve_config(OmegaConf.load(run_dir / "config.yaml"))
    state = load_file(run_dir / "checkpoints" / "last.pt", kind="checkpoint")  # read-only
    pipe = make_pipeline(cfg)
    pipe.agent.loss.load_state_dict(state["loss"])
    if ReplayFiles.holds_files(state["buffer"]):  # the rows are in the run's segment files
        ReplayFiles(run_dir / REPLAY_DIR).load(pipe.buffer, state["buffer"])
    else:
        pipe.buffer.load_state_dict(state["buffer"])
    obs = pipe.buffer.sample(samples)["observation"]
    with torch.no_grad():
        td = pipe.agent.actor(TensorDict({"observation": obs}, [obs.shape[0]]))
    if "action_logits" not in td.keys():
        raise ValueError(f"{run_dir}: the actor has no pre-tanh output (a deterministic actor "
                         "of DDPG / TD3 is needed)")
    logits, action = td["action_logits"], td["action"]
    loss = pipe.agent.loss
    critic = getattr(loss, "value_network", None) or loss.qvalue_network
    params = getattr(loss, "value_network_params", None)
    if params is None:
        params = loss.qvalue_network_params[0]
    x = TensorDict({"observation": obs, "action": action.clone().requires_grad_(True)}, [obs.shape[0]])
    with params.to_module(critic):
        q = critic(x)["state_action_value"]
    grad = torch.autograd.grad(q.sum(), x["action"])[0]
    qs = torch.tensor([0.05, 0.25, 0.5, 0.75, 0.95])
    return {
        "saturated_share": (logits.abs() > 3).float().mean(0).tolist(),
        "action_quantiles_5_25_50_75_95": [torch.quantile(action[:, i], qs).tolist()
                                           for i in range(action.shape[-1])],
        "dq_da_mean": grad.mean(0).tolist(),
        "dq_da_positive_share": (grad > 0).float().mean(0).tolist(),
        "q_mean": [float(q.mean())],
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("--samples", type=int, default=4096)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    report = saturation_report(args.run_dir, samples=args.samples)
    for k, v in report.items():
        print(f"{k}: {v}")
    return report


if __name__ == "__main__":
    main()
