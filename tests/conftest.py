"""Shared test setup."""

import torch

# Tiny tensors run fastest on one intra-op thread; several threads per process oversubscribe
# a 2-core CI machine and make each small op milliseconds slower.
torch.set_num_threads(1)
