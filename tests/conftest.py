"""Shared test settings: one torch thread (the suite runs on 2 shared cores; more threads only contend)."""

import torch

torch.set_num_threads(1)
