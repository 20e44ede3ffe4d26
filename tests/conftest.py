"""Shared test settings: one torch thread (small convs on 2 shared cores run fastest single-threaded)."""

import torch

torch.set_num_threads(1)
