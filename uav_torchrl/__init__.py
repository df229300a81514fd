"""uav_torchrl."""
