"""Test-wide settings: deterministic, single-threaded numerics on a 2-core machine."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

import torch

torch.set_num_threads(1)
torch.use_deterministic_algorithms(True)
