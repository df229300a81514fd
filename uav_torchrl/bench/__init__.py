"""Benchmarks of uav_torchrl: ``python -m uav_torchrl.bench {env,throughput,learner,train,soak} [--json FILE]``.

Each subcommand lives in its own module of this package (``env.py``, ``throughput.py``,
``learner.py``, ``train.py``, ``soak.py``) that defines ``add_arguments(parser)`` and
``run(args) -> (table: str, figures)``; ``figures`` is what goes under the subcommand's key of
the JSON file. See :mod:`.__main__`. ``stock_tuned.py`` holds the stock TorchRL update as
TorchRL's own training scripts tune it, one of the variants ``learner`` times.
"""

#: Subcommand -> module of this package that implements it (imported lazily).
SUBCOMMANDS = {
    "env": "uav_torchrl.bench.env",
    "throughput": "uav_torchrl.bench.throughput",
    "learner": "uav_torchrl.bench.learner",
    "train": "uav_torchrl.bench.train",
    "soak": "uav_torchrl.bench.soak",
}
