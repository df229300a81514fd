"""``python -m uav_torchrl.bench learner``: our update against the stock TorchRL update.

Both make the same updates of the paper's networks (actor 38x100x100x2, critic 40x100x100x1,
mini-batch 256) from the same initial weights, on the same mini-batch indices (both draw
them with the same ``torch.randint`` call from identically seeded generators):

- *stock*: ``ReplayBuffer(LazyTensorStorage, RandomSampler).sample()`` -> ``DDPGLoss`` (or
  ``TD3Loss``) -> one backward of the summed losses -> ``torch.optim.Adam`` (default
  implementation) -> ``SoftUpdate.step()`` every ``K`` updates;
- *ours*: :class:`~uav_torchrl.trainers.Update` on a :class:`~uav_torchrl.trainers.TransitionReplay`
  with fused Adam and TorchRL's ``SoftUpdate``, eager and under ``torch.compile``.

Rounds of each variant are interleaved and the median per-update time is reported, with the
ratio stock / ours. The largest parameter difference to the stock path at the end shows the
results are equal: to the last bit for DDPG when our update uses the stock's (unfused) Adam,
to rounding with fused Adam (whose rounding Adam amplifies where a gradient is near zero).
``stock_core_ms`` is the stock loss + backward + Adam on a batch
sampled once (no sampling, no soft update). ``stock_tuned`` is the stock update as TorchRL's
own training scripts tune it (:mod:`uav_torchrl.bench.stock_tuned`: compilable storage, fused
Adam, the whole step through ``compile_with_warmup``), timed by ``torch.utils.benchmark.Timer``
in the same interleaved rounds; ``ours_best / stock_tuned`` is the faster of ours and
ours_compiled over it. Its mini-batches come from TorchRL's own sampler, so its parameters are
not compared.

``floor`` (DDPG only) is the arithmetic of one DDPG update and nothing else: the 28 matrix
products of :func:`floor_gemms` (forward and backward passes of both losses, with the
networks' own weight shapes) as plain ``torch.addmm`` / ``torch.mm`` calls on preallocated
tensors, plus the ReLU masks. No autograd, optimiser, sampling or Python module machinery. It
is what this CPU needs per update at the least; ``ours_compiled / floor`` says how much of our
update is overhead.
"""
from __future__ import annotations

import argparse
import statistics
import time
import warnings

import torch
from tensordict import TensorDict

__all__ = ["add_arguments", "run"]

KEYS = ["observation", "action", ("next", "observation"), ("next", "reward"),
        ("next", "done"), ("next", "terminated"), ("next", "truncated")]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--algo", choices=["ddpg", "td3", "sac"], default="ddpg")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--buffer-size", type=int, default=10_000)
    parser.add_argument("--updates", type=int, default=100, help="updates per timed round")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds per variant")
    parser.add_argument("--target-update-interval", type=int, default=1,
                        help="K (1: a soft update after every update, TorchRL's usual recipe)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile variant")
    parser.add_argument("--device", default="cpu")


def _transitions(n: int, device) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    terminated = torch.rand(n, 1, generator=g) < 0.05
    return TensorDict({
        "observation": torch.randn(n, 38, generator=g),
        "action": torch.rand(n, 2, generator=g) * torch.tensor([1.0, 2.0]) - torch.tensor([0.0, 1.0]),
        ("next", "observation"): torch.randn(n, 38, generator=g),
        ("next", "reward"): torch.randn(n, 1, generator=g),
        ("next", "done"): terminated.clone(), ("next", "terminated"): terminated,
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n]).to(device)


def _agent(algo: str, device):
    from uav_torchrl.envs import UAVWorldEnv
    from uav_torchrl.pipeline.agent import build_agent
    from uav_torchrl.pipeline.config import resolve_config

    cfg = resolve_config({"algo": {"name": algo}, "device": str(device)})
    spec = UAVWorldEnv(batch_size=1, device=device).action_spec_unbatched
    return build_agent(cfg, 38, spec, seed=0, device=device), cfg


class _Variant:
    """One way of updating; ``round(n)`` makes ``n`` updates with its own global-RNG stream."""

    def __init__(self, name: str, step_n, loss) -> None:
        self.name, self._step_n, self.loss = name, step_n, loss
        self.rng = torch.random.get_rng_state()
        self.times: list[float] = []
        self.cpu_times: list[float] = []

    def round(self, n: int, timed: bool = True) -> float:
        torch.random.set_rng_state(self.rng)  # TD3's smoothing noise: same draws in every variant
        start, cpu = time.perf_counter(), time.process_time()
        self._step_n(n)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
        self.rng = torch.random.get_rng_state()
        if timed:
            self.times.append(1e3 * elapsed / n)
            self.cpu_times.append(1e3 * cpu / n)
        return elapsed


def _stock(algo: str, data: TensorDict, args, device) -> _Variant:
    from torchrl.data import LazyTensorStorage, RandomSampler, ReplayBuffer
    from torchrl.objectives import SoftUpdate

    agent, cfg = _agent(algo, device)
    loss = agent.loss
    rb = ReplayBuffer(storage=LazyTensorStorage(args.buffer_size, device=device),
                      sampler=RandomSampler(), batch_size=args.batch_size,
                      generator=torch.Generator(device=device).manual_seed(1))
    rb.extend(data)
    opts = {k: torch.optim.Adam([p for g in o.param_groups for p in g["params"]],
                                lr=o.param_groups[0]["lr"], eps=cfg.algo.adam_eps)
            for k, o in agent.optimizers.items()}
    updater = SoftUpdate(loss, tau=cfg.algo.tau)
    delay = cfg.algo.policy_delay if algo == "td3" else 1
    count = [0]

    def step_n(n: int) -> None:
        for _ in range(n):
            count[0] += 1
            policy = count[0] % delay == 0
            out = loss(rb.sample())
            total = sum(out[k] for k in out.keys()
                        if k.startswith("loss") and (policy or k != "loss_actor"))
            total.backward()
            for name, opt in opts.items():
                if policy or name != "actor":
                    opt.step()
                opt.zero_grad(set_to_none=True)
            if count[0] % args.target_update_interval == 0:
                updater.step()

    return _Variant("stock", step_n, loss)


def _stock_core(algo: str, data: TensorDict, args, device) -> _Variant:
    agent, cfg = _agent(algo, device)
    loss = agent.loss
    opts = [torch.optim.Adam([p for g in o.param_groups for p in g["params"]],
                             lr=o.param_groups[0]["lr"], eps=cfg.algo.adam_eps)
            for o in agent.optimizers.values()]
    batch = data[: args.batch_size].clone()

    def step_n(n: int) -> None:
        for _ in range(n):
            out = loss(batch)
            sum(out[k] for k in out.keys() if k.startswith("loss")).backward()
            for opt in opts:
                opt.step()
                opt.zero_grad(set_to_none=True)

    return _Variant("stock_core", step_n, loss)


class _TimerVariant(_Variant):
    """One update per ``step()`` call; a timed round is ``Timer.timeit(n)`` of
    ``torch.utils.benchmark`` (its own warm-up of ``max(n // 100, 2)`` calls first)."""

    def __init__(self, name: str, step, loss, threads: int) -> None:
        from torch.utils.benchmark import Timer

        super().__init__(name, None, loss)
        self._step = step
        self._timer = Timer(stmt="step()", globals={"step": step}, num_threads=threads)

    def round(self, n: int, timed: bool = True) -> float:
        torch.random.set_rng_state(self.rng)
        start, cpu = time.perf_counter(), time.process_time()
        if timed:
            per_update = self._timer.timeit(n).median
            calls = n + max(n // 100, 2)
        else:
            for _ in range(n):
                self._step()
            calls = n
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
        self.rng = torch.random.get_rng_state()
        if timed:
            self.times.append(1e3 * per_update)
            self.cpu_times.append(1e3 * cpu / calls)
        return elapsed


def _stock_tuned(algo: str, data: TensorDict, args, device) -> _TimerVariant:
    from uav_torchrl.bench.stock_tuned import StockTunedUpdate

    agent, cfg = _agent(algo, device)
    update = StockTunedUpdate(algo, agent.loss, agent.optimizers, data,
                              batch_size=args.batch_size, buffer_size=args.buffer_size,
                              tau=cfg.algo.tau, adam_eps=cfg.algo.adam_eps,
                              policy_delay=cfg.algo.policy_delay if algo == "td3" else 1,
                              target_update_interval=args.target_update_interval,
                              device=device, compile=not args.no_compile)
    variant = _TimerVariant("stock_tuned", update.step, agent.loss, args.threads)
    variant.update = update
    return variant


def _ours(algo: str, data: TensorDict, args, device, compile: bool, fused: bool = True) -> _Variant:
    from uav_torchrl.trainers import TransitionReplay, Update

    agent, cfg = _agent(algo, device)
    if not fused:  # torch's default Adam, as the stock path: results equal to the last bit
        agent.optimizers = {k: torch.optim.Adam([p for g in o.param_groups for p in g["params"]],
                                                lr=o.param_groups[0]["lr"], eps=cfg.algo.adam_eps)
                            for k, o in agent.optimizers.items()}
    replay = TransitionReplay(args.buffer_size, keys=KEYS, device=device,
                              generator=torch.Generator(device=device).manual_seed(1))
    replay.extend(data)
    update = Update.for_loss(agent.loss, agent.optimizers, source=replay,
                             batch_size=args.batch_size, tau=cfg.algo.tau,
                             target_update_interval=args.target_update_interval,
                             policy_delay=cfg.algo.policy_delay if algo == "td3" else 1,
                             compile=compile)
    variant = _Variant("ours_compiled" if compile else "ours", update.run, agent.loss)
    variant.compiled = update.compiled
    return variant


def _linears(module: torch.nn.Module) -> list[torch.nn.Linear]:
    layers = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
    if not layers:
        raise ValueError(f"bench learner floor: no Linear layer in {type(module).__name__}")
    return layers


def floor_gemms(actor: list[torch.nn.Linear], critic: list[torch.nn.Linear],
                batch: int) -> list[tuple[int, int, int]]:
    """The ``(m, k, n)`` matrix products of one DDPG update (``[m, k] @ [k, n]``).

    Forward: Q(s, a), mu'(s'), Q'(s', a'), mu(s), Q(s, mu(s)): 3 critic and 2 actor passes.
    Backward of the critic loss: every critic weight gradient and the input gradients of all
    layers but the first. Backward of the actor loss (TorchRL's ``DDPGLoss`` detaches the
    critic's parameters): the critic's input gradients down to the action, then the actor's
    weight gradients and input gradients of all layers but the first.
    """
    def fwd(layers):
        return [(batch, l.in_features, l.out_features) for l in layers]

    def wgrad(layers):
        return [(l.in_features, batch, l.out_features) for l in layers]

    def igrad(layers, first: bool):
        return [(batch, l.out_features, l.in_features) for l in (layers if first else layers[1:])]

    return (3 * fwd(critic) + 2 * fwd(actor) + wgrad(critic) + igrad(critic, False)
            + igrad(critic, True) + wgrad(actor) + igrad(actor, False))


def _floor(args, device) -> _Variant:
    agent, _ = _agent("ddpg", device)
    actor, critic = _linears(agent.actor), _linears(agent.loss.value_network)
    shapes = floor_gemms(actor, critic, args.batch_size)
    g = torch.Generator(device=device).manual_seed(0)
    ops = []
    for m, k, n in shapes:  # one output buffer per product, as an autograd graph holds them
        a = torch.randn(m, k, generator=g, device=device)
        b = torch.randn(k, n, generator=g, device=device)
        ops.append((a, b, torch.empty(m, n, device=device), torch.zeros(n, device=device)))
    n_forward = 3 * len(critic) + 2 * len(actor)
    # ReLU of every hidden output of the 5 forward passes; its mask applied to the gradient
    # at every hidden layer the backward passes cross (2 + 2 in the critic, 2 in the actor)
    hidden = critic[:-1] * 3 + actor[:-1] * 2
    relus = [torch.randn(args.batch_size, l.out_features, generator=g, device=device) for l in hidden]
    backward_hidden = critic[:-1] * 2 + actor[:-1]
    # gradients start as normal draws, not torch.empty: uninitialised memory can hold
    # denormals or NaNs, whose arithmetic is slower and would skew the floor
    masks = [(torch.randn(args.batch_size, l.out_features, generator=g, device=device) > 0,
              torch.randn(args.batch_size, l.out_features, generator=g, device=device))
             for l in backward_hidden]

    def step_n(n: int) -> None:
        for _ in range(n):
            for i, (a, b, out, bias) in enumerate(ops):
                if i < n_forward:  # forward products add the bias
                    torch.addmm(bias, a, b, out=out)
                else:
                    torch.mm(a, b, out=out)
            for r in relus:
                torch.relu(r)
            for mask, grad in masks:
                torch.mul(grad, mask, out=grad)

    variant = _Variant("floor", step_n, None)
    variant.gemms = len(shapes)
    variant.mflop = 2e-6 * sum(m * k * n for m, k, n in shapes)
    return variant


def _max_diff(a: torch.nn.Module, b: torch.nn.Module) -> float:
    sa, sb = a.state_dict(), b.state_dict()
    return max(float((sa[k].float() - sb[k].float()).abs().max()) for k in sa if sa[k].numel())


def run(args: argparse.Namespace) -> tuple[str, dict]:
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    warnings.filterwarnings("ignore", category=UserWarning, module="torchrl")
    data = _transitions(args.buffer_size, device)
    variants = [_stock(args.algo, data, args, device), _ours(args.algo, data, args, device, False)]
    compile_s = None
    if not args.no_compile:
        compiled = _ours(args.algo, data, args, device, True)
        if compiled.compiled:  # no compiler (or UAV_TORCHRL_COMPILE=0): no compiled variant
            variants.append(compiled)
    core = _stock_core(args.algo, data, args, device)
    tuned = _stock_tuned(args.algo, data, args, device)
    extra = [core, tuned]
    floor = _floor(args, device) if args.algo == "ddpg" else None
    if floor is not None:
        extra.append(floor)
    for v in variants:  # warm-up; the compiled variant compiles here
        elapsed = v.round(20, timed=False)
        if v.name == "ours_compiled":
            compile_s = elapsed
    for v in extra:  # stock_tuned compiles here (compile_with_warmup: at its second call)
        elapsed = v.round(20, timed=False)
        if v is tuned:
            tuned_s = elapsed
    for _ in range(args.rounds):
        for v in [*variants, *extra]:
            v.round(args.updates)
    ms = {v.name: statistics.median(v.times) for v in [*variants, *extra]}
    cpu_ms = {v.name: statistics.median(v.cpu_times) for v in [*variants, *extra]}
    diff = max(_max_diff(v.loss, variants[0].loss) for v in variants[1:])
    same_adam = _ours(args.algo, data, args, device, False, fused=False)  # untimed check
    same_adam.round(20 + args.rounds * args.updates, timed=False)
    diff_same_adam = _max_diff(same_adam.loss, variants[0].loss)
    figures = {
        "ours_ms": ms["ours"],
        "stock_ms": ms["stock"],
        "speedup": ms["stock"] / ms["ours"],
        "ours_compiled_ms": ms.get("ours_compiled"),
        "speedup_compiled": ms["stock"] / ms["ours_compiled"] if "ours_compiled" in ms else None,
        "compile_s": compile_s,
        # this process's CPU time per update (less disturbed by other load than wall-clock)
        "cpu_ms": cpu_ms,
        "stock_core_ms": ms["stock_core"],
        "stock_tuned_ms": ms["stock_tuned"],
        "ours_best_over_stock_tuned": min(ms["ours"], ms.get("ours_compiled", ms["ours"]))
        / ms["stock_tuned"],
        "stock_tuned_compiled": tuned.update.compiled,
        "stock_tuned_adam": tuned.update.adam,
        "stock_tuned_warmup_s": tuned_s,
        "max_abs_param_diff": diff,
        "max_abs_param_diff_same_adam": diff_same_adam,
        "algo": args.algo, "batch_size": args.batch_size, "threads": args.threads,
        "target_update_interval": args.target_update_interval,
        "updates_per_variant": 20 + args.rounds * args.updates, "device": str(device),
    }
    if floor is not None:
        best = ms.get("ours_compiled", ms["ours"])
        figures["floor"] = {"floor_ms": ms["floor"], "floor_cpu_ms": cpu_ms["floor"],
                            "gemms": floor.gemms, "mflop": floor.mflop,
                            "gflop_per_s": floor.mflop / ms["floor"],
                            "ours_over_floor": best / ms["floor"]}
    lines = [f"learner update, {args.algo}, batch {args.batch_size}, paper networks, "
             f"{args.threads} thread(s), K={args.target_update_interval}, device {device}",
             f"{'variant':<16}{'ms/update':>10}{'stock/x':>9}{'x/tuned':>9}{'cpu ms':>9}"
             f"{'stock/x':>9}"]
    for name in ("stock", "stock_core", "stock_tuned", "ours", "ours_compiled"):
        if name in ms:  # x/tuned: the variant's time over stock_tuned's (below 1: faster)
            lines.append(f"{name:<16}{ms[name]:>10.3f}{ms['stock'] / ms[name]:>9.2f}"
                         f"{ms[name] / ms['stock_tuned']:>9.2f}"
                         f"{cpu_ms[name]:>9.3f}{cpu_ms['stock'] / cpu_ms[name]:>9.2f}")
    best = min(("ours", "ours_compiled"), key=lambda k: ms.get(k, float("inf")))
    how = (f"compiled, {tuned.update.adam} Adam" if tuned.update.compiled else
           f"EAGER ({tuned.update.eager_reason}), {tuned.update.adam} Adam")
    lines.append(f"ours_best / stock_tuned: {figures['ours_best_over_stock_tuned']:.2f} "
                 f"({best} over stock_tuned, {how}; below 1: ours is faster)")
    if floor is not None:
        f = figures["floor"]
        lines.append(f"{'floor':<16}{ms['floor']:>10.3f}   (the bare arithmetic: {f['gemms']} "
                     f"matrix products, {f['mflop']:.1f} MFLOP, {f['gflop_per_s']:.1f} GFLOP/s; "
                     f"our best update is {f['ours_over_floor']:.2f}x it)")
    lines.append(f"max |param difference| vs stock after {figures['updates_per_variant']} "
                 f"updates: {diff:.2e} (fused Adam rounding), {diff_same_adam:.2e} with the "
                 f"stock's Adam")
    if compile_s is not None:
        lines.append(f"compile + 20 warm-up updates: {compile_s:.1f} s")
    lines.append(f"stock_tuned: 20 warm-up updates{' and its compile' * tuned.update.compiled}: "
                 f"{tuned_s:.1f} s")
    return "\n".join(lines), figures
