"""The files of a run under damage: fallback to the previous checkpoint, damaged metrics.csv,
malicious checkpoints, and what a resumed run then produces."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import torch
from _configs import compose_config, fast_overrides, resume

from uav_torchrl.pipeline import load_policy, train
from uav_torchrl.pipeline.checkpoint import NoGoodCheckpointError
from uav_torchrl.pipeline.safe_files import CorruptFileError, load_file

FAST = fast_overrides(max_steps=30, learning_episodes=4, attack_point=2)


def _cfg(run_dir: Path, *overrides: str, name: str = "robust_ddpg"):
    return compose_config(f"+experiment={name}", *FAST, f"output_dir={run_dir}", *overrides)


def _assert_same_run(a: Path, b: Path) -> None:
    assert (a / "metrics.csv").read_text() == (b / "metrics.csv").read_text()
    pa, pb = load_policy(a / "policy.pt")[0].state_dict(), load_policy(b / "policy.pt")[0].state_dict()
    assert pa.keys() == pb.keys() and all(torch.equal(pa[k], pb[k]) for k in pa)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    return train(_cfg(tmp_path_factory.mktemp("full") / "run")).run_dir


def test_truncated_last_checkpoint_falls_back_to_prev(tmp_path, full_run, caplog):
    cut = train(_cfg(tmp_path / "run"), stop_after_episodes=4).run_dir
    ckpts = cut / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == ["last.pt", "prev.pt"]
    last = ckpts / "last.pt"
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 3])
    with caplog.at_level(logging.WARNING):
        resumed = resume(cut)
    assert f"{last}: truncated or corrupt" in caplog.text
    assert "resuming from the previous checkpoint" in caplog.text and "prev.pt" in caplog.text
    assert (ckpts / "last.pt.corrupt").exists()
    assert resumed.summary["completed"] is True
    _assert_same_run(full_run, cut)


def test_truncated_metrics_csv_is_reported_and_rewritten(tmp_path, full_run, caplog):
    cut = train(_cfg(tmp_path / "run"), stop_after_episodes=2).run_dir
    metrics = cut / "metrics.csv"
    damaged = metrics.read_text()[:-7]
    metrics.write_text(damaged)
    with caplog.at_level(logging.WARNING):
        resume(cut)
    [line] = [r.getMessage() for r in caplog.records if "metrics.csv" in r.getMessage()]
    assert line.startswith(f"{metrics}: truncated") and "kept as metrics.csv.corrupt" in line
    assert (cut / "metrics.csv.corrupt").read_text() == damaged
    _assert_same_run(full_run, cut)


def test_resume_refuses_a_checkpoint_that_carries_code(tmp_path):
    cut = train(_cfg(tmp_path / "run", "trainer.checkpoint_every=100"), stop_after_episodes=1).run_dir
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    last = cut / "checkpoints" / "last.pt"
    torch.save({"format": "uav_torchrl.run/1", "x": Payload()}, last)
    with pytest.raises(NoGoodCheckpointError, match=rf"{last}: refused"):
        resume(cut)
    assert not marker.exists()


@pytest.mark.parametrize("damage, message", [
    (lambda t: t[: len(t) // 2], "config.yaml: changed or damaged since the run started"),
    (lambda t: t.replace("seed: 0", "seed: 1"), "config.yaml: changed or damaged since the run started"),
])
def test_resume_refuses_a_changed_config_yaml(tmp_path, damage, message):
    cut = train(_cfg(tmp_path / "run", "trainer.checkpoint_every=100"), stop_after_episodes=1).run_dir
    config = cut / "config.yaml"
    config.write_text(damage(config.read_text()))
    with pytest.raises(CorruptFileError, match=message):
        resume(cut)


def test_resume_names_a_damaged_run_json_or_unparsable_config(tmp_path):
    cut = train(_cfg(tmp_path / "run", "trainer.checkpoint_every=100"), stop_after_episodes=1).run_dir
    marker = cut / "run.json"
    good = marker.read_text()
    marker.write_text(good[:10])
    with pytest.raises(CorruptFileError, match=r"run\.json: corrupt JSON"):
        resume(cut)
    marker.write_text(good.replace('"config_sha256"', '"no_digest"'))  # as written before digests
    (cut / "config.yaml").write_text("trainer: [unclosed\n")
    with pytest.raises(CorruptFileError, match=r"config\.yaml: not valid YAML"):
        resume(cut)


def test_resume_refuses_a_config_yaml_naming_code(tmp_path):
    """Nothing in config.yaml is instantiated: a key the schema does not know is refused."""
    from omegaconf.errors import ConfigKeyError

    cut = train(_cfg(tmp_path / "run", "trainer.checkpoint_every=100"), stop_after_episodes=1).run_dir
    marker = cut / "run.json"
    marker.write_text(marker.read_text().replace('"config_sha256"', '"no_digest"'))
    config = cut / "config.yaml"
    config.write_text(config.read_text() + "payload:\n  _target_: os.system\n  command: touch pwned\n")
    with pytest.raises(ConfigKeyError, match="payload"):
        resume(cut)
    assert not (tmp_path / "pwned").exists() and not (cut / "pwned").exists()


def _segments(run_dir: Path, name: str) -> list[Path]:
    state = load_file(run_dir / "checkpoints" / name, kind="checkpoint")
    return [run_dir / "replay" / s["file"] for s in state["buffer"]["segments"]]


def test_checkpoints_name_replay_segments_instead_of_holding_rows(tmp_path, full_run):
    state = load_file(full_run / "checkpoints" / "last.pt", kind="checkpoint")
    assert state["buffer"]["storage"] is None and state["buffer"]["len"] > 0
    files = {p.name for p in (full_run / "replay").iterdir()}
    assert files == {p.name for n in ("last.pt", "prev.pt") for p in _segments(full_run, n)}


def test_damaged_newest_replay_segment_falls_back_to_prev(tmp_path, full_run, caplog):
    cut = train(_cfg(tmp_path / "run"), stop_after_episodes=4).run_dir
    [newest] = set(_segments(cut, "last.pt")) - set(_segments(cut, "prev.pt"))
    newest.write_bytes(newest.read_bytes()[:-3])
    with caplog.at_level(logging.WARNING):
        resumed = resume(cut)
    assert f"{newest}: truncated or damaged" in caplog.text
    assert "resuming from the previous checkpoint" in caplog.text
    assert resumed.summary["completed"] is True
    _assert_same_run(full_run, cut)


def test_damaged_shared_replay_segment_is_refused_naming_it(tmp_path):
    cut = train(_cfg(tmp_path / "run"), stop_after_episodes=4).run_dir
    [shared, *_] = sorted(set(_segments(cut, "last.pt")) & set(_segments(cut, "prev.pt")))
    data = bytearray(shared.read_bytes())
    data[len(data) // 2] ^= 0x10
    shared.write_bytes(bytes(data))
    with pytest.raises(NoGoodCheckpointError) as err:
        resume(cut)
    msg = str(err.value)
    assert "\n" not in msg and msg.count(f"{shared}: corrupt: its content does not match") == 2
    shared.unlink()
    with pytest.raises(NoGoodCheckpointError, match=f"{shared}: missing"):
        resume(cut)
