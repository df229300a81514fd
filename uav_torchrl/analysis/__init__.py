"""Analysis of finished training runs: re-flights, protocol and ablation tables, diagnostics.

Each module is a command-line tool (``python -m uav_torchrl.analysis.<tool> --help``):

- ``reflight``: ``python -m uav_torchrl.analysis.reflight RUN_DIR_OR_POLICY...
  [--worlds N] [--seed S]``: re-fly exported policies on fresh worlds, clean and disturbed;
  writes ``reflight.json`` beside each.
- ``protocol``: ``python -m uav_torchrl.analysis.protocol {collect,report,gather} ...
  --dest DEST``: gather protocol runs into ``DEST/runs/``, ``DEST/policies/`` and write
  ``DEST/learning/protocol.md`` with its figures.
- ``ablation``: ``python -m uav_torchrl.analysis.ablation STUDY.yaml --out DIR``: an ablation
  table and learning curves from a study file.
- ``exploration_cost``: ``python -m uav_torchrl.analysis.exploration_cost SETTING...``: what
  an exploration setting costs the hand-written controller.
- ``diagnostics``: ``python -m uav_torchrl.analysis.diagnostics RUN_DIR``: action saturation
  and the critic's gradient from a run's checkpoint.
- ``sb3_reference``: ``python -m uav_torchrl.analysis.sb3_reference --out DIR`` (or
  ``--compare SB3_DIR OUR_RUN_DIR``): stable-baselines3's SAC on our world, the outside
  yardstick (extra ``sb3``).

The tools read what a training run writes (``metrics.csv`` through
:func:`uav_torchrl.pipeline.episodes.read_metrics_csv`, ``summary.json``, ``reflight.json``,
exported policies and checkpoints); training never imports them.
"""
