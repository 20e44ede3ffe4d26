"""Stage 1: auxiliary pretraining of the visual encoder (§3.2, AN-Eq. 4-10).

Public API (what the search stage calls):

* :func:`collect_frames` -- simulator frames (RGB-D, normals, actions) into a shard store;
* :class:`~autonav.data.shards.FrameShards` -- a handle on such a store;
* :class:`AuxiliaryConfig` -- the stage's settings;
* :func:`train_auxiliary` -- SPOS training of a supernet, or training of one fixed encoder;
* :func:`evaluate_auxiliary` -- held-out depth / normals / egomotion metrics and the PNG grid.

Names are imported on first use, so importing one submodule (e.g. ``autonav.auxiliary.losses``) does
not load the others, and the search stage can import the trainer without the collection machinery.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from autonav.utils.lazy import lazy_getattr

_EXPORTS = {
    "CollectionSettings": "autonav.auxiliary.collect",
    "collect_frames": "autonav.auxiliary.collect",
    "TASKS": "autonav.auxiliary.config",
    "AuxiliaryConfig": "autonav.auxiliary.config",
    "evaluate_auxiliary": "autonav.auxiliary.evaluate",
    "training_mean_depth": "autonav.auxiliary.evaluate",
    "AuxiliaryHeads": "autonav.auxiliary.heads",
    "AuxiliaryResult": "autonav.auxiliary.trainer",
    "build_heads": "autonav.auxiliary.trainer",
    "distinct_paths": "autonav.auxiliary.trainer",
    "sample_path": "autonav.auxiliary.trainer",
    "train_auxiliary": "autonav.auxiliary.trainer",
    "FrameShards": "autonav.data.shards",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from autonav.auxiliary.collect import CollectionSettings, collect_frames
    from autonav.auxiliary.config import TASKS, AuxiliaryConfig
    from autonav.auxiliary.evaluate import evaluate_auxiliary, training_mean_depth
    from autonav.auxiliary.heads import AuxiliaryHeads
    from autonav.auxiliary.trainer import AuxiliaryResult, build_heads, distinct_paths, sample_path, train_auxiliary
    from autonav.data.shards import FrameShards


__getattr__ = lazy_getattr(__name__, _EXPORTS)
