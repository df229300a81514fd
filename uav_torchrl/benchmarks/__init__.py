"""Benchmarks: ``python -m uav_torchrl.benchmarks.env_throughput`` (world-steps per second)."""
