"""The run's logger: TorchRL's csv, tensorboard, wandb or mlflow logger, resumable without repeats.

:func:`open_run_logger` builds the backend named by ``logger.backend`` with TorchRL's
:func:`~torchrl.record.loggers.get_logger` and wraps it in :class:`RunLogger`, which the run
feeds its per-episode scalars (steps: episodes) and evaluation rows (steps: frames).

Resuming. The checkpoint holds the logger's identity (:meth:`RunLogger.state_dict`: backend,
directory, run name, the W&B or MLflow run id), so a resumed run logs into the very run it
logged to before. A run killed after its last checkpoint has logged rows that the checkpoint
does not cover, and the resumed run flies those episodes again, exactly. So before it logs
anything, the resumed logger reads from the backend the last step of every series it holds
(the CSV files, the TensorBoard event files, the MLflow run's metric history; for W&B, whose
offline files cannot be read back, the steps the logger itself records in
``logs/wandb_steps.json`` after each batch of rows, so at most the rows in flight at the kill
repeat) and drops rows at or below it: every series stays strictly increasing in step, with no
gap and no repeat.
"""

from __future__ import annotations

import json
import os
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Mapping

from omegaconf import DictConfig, OmegaConf

from uav_torchrl.pipeline.schema import LoggerBackend
from uav_torchrl.pipeline.validation import ConfigError

__all__ = ["RunLogger", "open_run_logger", "check_backend", "flat_hparams", "BACKEND_EXTRAS"]

#: The package each backend imports, and the extra that installs it.
BACKEND_EXTRAS = {LoggerBackend.tensorboard: ("tensorboard", "tensorboard"),
                  LoggerBackend.wandb: ("wandb", "wandb"),
                  LoggerBackend.mlflow: ("mlflow", "mlflow")}
#: Directory names under the run's ``logs/`` (csv and tensorboard keep TorchRL's layout).
_LOCAL_NAMES = {LoggerBackend.csv: "csv", LoggerBackend.tensorboard: "tensorboard"}
_WANDB_STEPS = "wandb_steps.json"


def check_backend(cfg: DictConfig) -> LoggerBackend:
    """``logger.backend``, or a :class:`ConfigError` naming the extra when its package is missing."""
    backend = LoggerBackend(getattr(cfg.logger.backend, "value", cfg.logger.backend))
    if backend in BACKEND_EXTRAS:
        package, extra = BACKEND_EXTRAS[backend]
        try:
            __import__(package)
        except ImportError as err:
            raise ConfigError(f"logger.backend={backend.value} needs the '{package}' package: "
                              f"pip install 'uav_torchrl[{extra}]'") from err
    return backend


def flat_hparams(cfg: DictConfig) -> dict[str, Any]:
    """The resolved config as ``{"algo.actor_lr": 3e-4, ...}``: one flat key per leaf, values
    kept as numbers, booleans and strings (lists as their text), which every backend accepts."""
    out: dict[str, Any] = {}

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, Mapping):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            out[prefix] = node if isinstance(node, (bool, int, float, str)) else str(node)

    walk("", OmegaConf.to_container(cfg, resolve=True, enum_to_str=True))
    return out


class RunLogger:
    """A TorchRL logger that drops rows the backend already holds (see the module docstring).

    ``floors`` maps a series to the last step the backend holds; ``identity`` is what
    :meth:`state_dict` returns, for the checkpoint.
    """

    def __init__(self, logger, identity: dict[str, Any], floors: Mapping[str, int] | None = None,
                 steps_file: Path | None = None) -> None:
        self.logger = logger
        self.identity = identity
        self.floors = dict(floors or {})
        self._steps_file = steps_file
        self._last: dict[str, int] = dict(self.floors)

    @property
    def backend(self) -> LoggerBackend:
        return LoggerBackend(self.identity["backend"])

    def log_hparams(self, cfg: DictConfig) -> None:
        self.logger.log_hparams(flat_hparams(cfg))

    def log_scalars(self, values: Mapping[str, float], step: int) -> None:
        """Log every ``name: value`` at ``step``, except series that already hold ``step``."""
        logged = False
        for name, value in values.items():
            if step <= self.floors.get(name, -1):
                continue
            self.logger.log_scalar(name, float(value), step=step)
            self._last[name] = step
            logged = True
        if logged and self._steps_file is not None:
            _write_json(self._steps_file, self._last)

    def state_dict(self) -> dict[str, Any]:
        state = dict(self.identity)
        if self.backend is LoggerBackend.wandb:
            state["torchrl"] = self.logger.state_dict()
        return state

    def close(self) -> None:
        self.logger.shutdown()
        if self.backend is LoggerBackend.mlflow:
            import mlflow

            mlflow.end_run()  # TorchRL's shutdown leaves MLflow's active run open


def open_run_logger(cfg: DictConfig, run_dir: Path, state: Mapping[str, Any] | None = None, *,
                    resumed: bool = False) -> RunLogger:
    """The run's logger: a new logged run (its hyper-parameters logged once), or with ``state``
    (:meth:`RunLogger.state_dict` from the checkpoint) the run it names, continued. ``resumed``
    without ``state`` (a checkpoint written before the logger kept a state) continues a csv or
    tensorboard log directory the same way."""
    from torchrl.record.loggers import get_logger

    backend = check_backend(cfg)
    logs = Path(run_dir) / "logs"
    if state is not None and LoggerBackend(state["backend"]) is not backend:
        raise ConfigError(f"logger.backend={backend.value}: this run logged to "
                          f"{state['backend']}; resume it with logger.backend={state['backend']}")
    name = state["run_name"] if state else _run_name(cfg)
    identity = {"backend": backend.value, "run_name": name, "project": cfg.logger.project}
    if backend in _LOCAL_NAMES:
        logger = get_logger(backend.value, logger_name=str(logs), experiment_name=_LOCAL_NAMES[backend])
        floors = _local_floors(backend, logs / _LOCAL_NAMES[backend]) if resumed else {}
        return _started(RunLogger(logger, identity, floors), cfg, resumed)
    if backend is LoggerBackend.wandb:
        # WANDB_MODE=offline (wandb's own switch) writes an offline run under logs/wandb/
        logger = get_logger("wandb", logger_name=str(logs), experiment_name=name,
                            state_dict=state["torchrl"] if state else None,
                            wandb_kwargs={"project": cfg.logger.project})
        steps = logs / _WANDB_STEPS
        floors = json.loads(steps.read_text()) if state and steps.exists() else {}
        return _started(RunLogger(logger, identity, floors, steps_file=steps), cfg, resumed)
    # mlflow: one experiment per project, one MLflow run per training run
    uri = cfg.logger.mlflow_uri or str(logs / "mlruns")
    with _resuming_mlflow_run(state["run_id"] if state else None):
        if "://" in uri:  # a tracking server or database: get_logger takes directories only
            from torchrl.record.loggers import MLFlowLogger

            logger = MLFlowLogger(exp_name=cfg.logger.project, tracking_uri=uri)
        else:
            # MLflow keeps its file store in maintenance mode and asks for this opt-in to use it
            os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
            logger = get_logger("mlflow", logger_name=uri, experiment_name=cfg.logger.project)
            uri = Path(os.path.abspath(uri)).as_uri()
    import mlflow

    run_id = logger.experiment.info.run_id
    identity.update(run_id=run_id, mlflow_uri=uri)
    floors = {}
    if state:
        client = mlflow.MlflowClient(tracking_uri=uri)
        floors = {k: max(m.step for m in client.get_metric_history(run_id, k))
                  for k in client.get_run(run_id).data.metrics}
    else:
        mlflow.set_tag("mlflow.runName", name)
    return _started(RunLogger(logger, identity, floors), cfg, resumed)


# ---- helpers ------------------------------------------------------------------------------------
def _run_name(cfg: DictConfig) -> str:
    if cfg.logger.run_name:
        return str(cfg.logger.run_name)
    return f"{cfg.experiment_name}_seed{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"


def _started(logger: RunLogger, cfg: DictConfig, resumed: bool) -> RunLogger:
    if not resumed:  # a resumed run has logged them already
        logger.log_hparams(cfg)
    return logger


@contextmanager
def _resuming_mlflow_run(run_id: str | None):
    """MLflow's documented way to continue a run: ``MLFLOW_RUN_ID`` while the run starts."""
    if run_id is None:
        yield
        return
    before = os.environ.get("MLFLOW_RUN_ID")
    os.environ["MLFLOW_RUN_ID"] = run_id
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MLFLOW_RUN_ID", None)
        else:
            os.environ["MLFLOW_RUN_ID"] = before


def _local_floors(backend: LoggerBackend, directory: Path) -> dict[str, int]:
    """The last step of every series in a csv or tensorboard log directory."""
    if backend is LoggerBackend.csv:
        return _csv_floors(directory / "scalars")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    if not directory.exists():
        return {}
    acc = EventAccumulator(str(directory), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: max(e.step for e in acc.Scalars(tag)) for tag in acc.Tags()["scalars"]}


def _csv_floors(directory: Path) -> dict[str, int]:
    """Last step per TorchRL CSV scalar file (``step,value`` lines); a line cut by a kill is
    removed from its file, so the series continues on a fresh line."""
    floors = {}
    for path in sorted(directory.rglob("*.csv")) if directory.exists() else ():
        text = path.read_text()
        if text and not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]
            path.write_text(text)
        lines = text.splitlines()
        if lines:
            floors[path.relative_to(directory).with_suffix("").as_posix()] = int(lines[-1].split(",")[0])
    return floors


def _write_json(path: Path, data: dict) -> None:
    # renamed into place but not fsync-ed (safe_files.atomic_write_text would): it is written
    # after every logged batch, and a lost update only repeats rows of the kill's last moments
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)
