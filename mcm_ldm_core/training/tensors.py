"""Helpers every training stage shares (:mod:`.stages`, :mod:`.distill`, :mod:`.eval_stages`): arrays to tensors,
batches in chunks, every clip's tiling windows, frozen networks, and the fixed seed of every validation."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file
from torch import Tensor, nn

from ..windows import ClipWindows

VALIDATION_SEED = 20240601  # fixed windows / noise of every validation
EVAL_BATCH = 256  # windows per forward pass in validation and embedding


def tensor(x: np.ndarray, device: torch.device) -> Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).to(device)


def chunks(n: int, size: int = EVAL_BATCH) -> list[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


def all_tiles(windows: ClipWindows) -> tuple[np.ndarray, np.ndarray]:
    """Every clip's tiling windows (K, W, 263) and the clip index of each."""
    tiles = [windows.tiles(i) for i in range(len(windows))]
    owner = np.concatenate([np.full(len(t), i) for i, t in enumerate(tiles)])
    return np.concatenate(tiles), owner


def frozen(module: nn.Module, weights: Any, device: torch.device) -> nn.Module:
    module.load_state_dict(load_file(str(weights)))
    module.to(device).eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module
