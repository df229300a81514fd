"""Shared test setup."""

import os

import torch

# Tiny tensors run fastest on one intra-op thread; several threads per process oversubscribe
# a 2-core CI machine and make each small op milliseconds slower.
torch.set_num_threads(1)
# Every UAVWorldEnv steps eagerly unless a test asks for torch.compile (compiling takes
# seconds per shape); tests of the compiled path set compile_step=True and clear this.
os.environ.setdefault("UAV_TORCHRL_COMPILE", "0")
