"""``python -m uav_torchrl.bench {env,throughput,learner,train,soak} [--json FILE] [options]``
(or the console script ``uav-bench`` with the same arguments).

Dispatches to the subcommand's module (see :data:`uav_torchrl.bench.SUBCOMMANDS`), imported
only when that subcommand runs. A subcommand module defines:

* ``add_arguments(parser: argparse.ArgumentParser) -> None``: its own options;
* ``run(args: argparse.Namespace) -> tuple[str, object]``: measures, returns the printed table
  and the JSON-serialisable figures stored under the subcommand's key (``env``, ``throughput``,
  ``learner``, ``train``, ``soak``) of ``--json FILE``. An existing file keeps the other
  subcommands' keys.

A subcommand whose module is not written yet prints "not available yet" and exits with 2.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
from datetime import datetime, timezone

from uav_torchrl.bench import SUBCOMMANDS


def machine_line() -> str:
    """One line naming the machine and its load (timings on a shared machine are noisy)."""
    import torch

    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.machine()} "
            f"{platform.processor() or ''} cpus={os.cpu_count()}, torch {torch.__version__}, "
            f"load avg {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}").replace("  ", " ")


def _load(name: str):
    try:
        return importlib.import_module(SUBCOMMANDS[name])
    except ModuleNotFoundError as err:
        if err.name == SUBCOMMANDS[name]:
            return None
        raise


def write_json(path: str, key: str, figures) -> None:
    """Store ``figures`` under ``key`` of the JSON file ``path``, keeping its other keys."""
    data = {}
    if os.path.exists(path):
        with open(path) as f:
            data = json.load(f)
        if not isinstance(data, dict):
            raise ValueError(f"--json {path}: holds no JSON object; choose another file")
    data[key] = figures
    data.setdefault("machine", {})[key] = machine_line()
    tmp = f"{path}.tmp"
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    # the usage line names the command that started it: the console script or the module
    prog = "uav-bench" if os.path.basename(sys.argv[0]) == "uav-bench" else "python -m uav_torchrl.bench"
    parser = argparse.ArgumentParser(prog=prog, description="uav_torchrl benchmarks")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(SUBCOMMANDS) + "}")
    modules = {}
    for name in SUBCOMMANDS:
        p = sub.add_parser(name)
        p.add_argument("--json", default=None, metavar="FILE",
                       help=f"write the figures under the key {name!r} of this JSON file")
        modules[name] = _load(name)
        if modules[name] is not None:
            modules[name].add_arguments(p)
    args, unknown = parser.parse_known_args(argv)
    module = modules[args.command]
    if module is None:
        print(f"bench {args.command}: not available yet")
        return 2
    if unknown:
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    print(f"bench {args.command}: {machine_line()}", flush=True)
    table, figures = module.run(args)
    print(table)
    if args.json:
        write_json(args.json, args.command, figures)
        print(f"wrote {args.json} (key {args.command!r})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
