"""The ``python -m uav_torchrl.bench`` dispatcher: lazy subcommands and the shared JSON file."""

import json
import sys
import types

from uav_torchrl import bench
from uav_torchrl.bench.__main__ import main


def _fake_module(monkeypatch, name, figures):
    mod = types.ModuleType(name)
    mod.add_arguments = lambda p: p.add_argument("--n", type=int, default=1)
    mod.run = lambda args: (f"table n={args.n}", {**figures, "n": args.n})
    monkeypatch.setitem(sys.modules, name, mod)


def test_missing_subcommand_module_says_not_available(monkeypatch, capsys):
    monkeypatch.setitem(bench.SUBCOMMANDS, "learner", "uav_torchrl.bench._no_such_module")
    assert main(["learner", "--whatever"]) == 2
    assert "not available yet" in capsys.readouterr().out


def test_subcommand_runs_and_json_keeps_other_keys(monkeypatch, tmp_path, capsys):
    _fake_module(monkeypatch, "fake_bench_a", {"a": 1})
    _fake_module(monkeypatch, "fake_bench_b", {"b": 2})
    monkeypatch.setattr(bench, "SUBCOMMANDS", {"env": "fake_bench_a", "learner": "fake_bench_b"})
    monkeypatch.setattr(sys.modules["uav_torchrl.bench.__main__"], "SUBCOMMANDS", bench.SUBCOMMANDS)
    out = tmp_path / "b.json"
    assert main(["env", "--n", "3", "--json", str(out)]) == 0
    assert "table n=3" in capsys.readouterr().out
    assert main(["learner", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["env"] == {"a": 1, "n": 3}
    assert data["learner"] == {"b": 2, "n": 1}
    assert set(data["machine"]) == {"env", "learner"}


def test_bench_env_rows_have_the_documented_keys(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["env", "--batch-sizes", "2", "--threads", "1", "--modes", "eager",
                 "--world-steps", "10", "--numpy-world-steps", "20", "--json", str(out)]) == 0
    assert "world-steps/s" in capsys.readouterr().out
    (row,) = json.loads(out.read_text())["env"]
    assert {"B", "threads", "compiled", "world_steps_per_s",
            "numpy_ref_world_steps_per_s"} <= set(row)
    assert row["B"] == 2 and row["threads"] == 1 and row["compiled"] is False
    assert row["world_steps_per_s"] > 0 and row["numpy_ref_world_steps_per_s"] > 0


def test_bench_throughput_rows_and_files_have_the_documented_keys(tmp_path, capsys):
    out, csv = tmp_path / "bench.json", tmp_path / "rows.csv"
    assert main(["throughput", "--batch-sizes", "2", "--steps", "2", "--numpy-world-steps", "5",
                 "--out", str(csv), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "torchrl/numpy" in printed and f"wrote {csv}" in printed
    figures = json.loads(out.read_text())["throughput"]
    assert set(figures) == {"setup", "steps", "numpy_world_steps", "rows"}
    (row,) = figures["rows"]
    assert set(row) == {"batch_size", "torchrl", "torchrl_check", "torchrl_noreset", "raw",
                        "numpy", "ratio"}
    assert row["batch_size"] == 2 and row["torchrl"] > 0 and row["numpy"] > 0
    head, line = csv.read_text().splitlines()
    assert head.split(",")[0] == "batch_size" and line.split(",")[0] == "2"
