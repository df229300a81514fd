# `python -m uav_torchrl.train --help`: the groups, presets and every key with its description,
# read from conf/ and the schema (uav_torchrl/pipeline/help.py).
app_name: uav_torchrl.train
header: ""
footer: ""
template: ${uav_help:}
