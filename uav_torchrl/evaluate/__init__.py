"""Evaluation of trained policies: Experiments I-III, Table 3 and an attacked evaluation.

``python -m uav_torchrl.evaluate`` (:mod:`uav_torchrl.evaluate.__main__`) is a thin Hydra app
around :func:`~uav_torchrl.evaluate.app.evaluate`; ``conf/evaluate.yaml`` holds every setting.
Modules: ``world`` (the evaluation's world from the config), ``agents`` (the policy set and the
controller), ``work_units`` (one agent on one set of paired worlds, cached), ``stats`` (Friedman,
Nemenyi, IQM intervals), ``paper`` (the paper's numbers), ``learning_world`` (the world each
training run learnt in), ``report`` (results.json, details.json, REPORT.md), ``figures`` (the
report's PNGs), ``app`` (the whole evaluation).
"""

from uav_torchrl.evaluate.app import EvaluationResult, evaluate

__all__ = ["evaluate", "EvaluationResult"]
