"""Generic on-disk stores of per-frame arrays (frames, triplets, demonstrations) and their one writer."""

from autonav.data.collect import ShardJob, collect_shards, shard_file
from autonav.data.shards import (
    INDEX_NAME,
    FrameShards,
    ShardStream,
    read_index,
    write_index,
    write_shard,
)

__all__ = ["INDEX_NAME", "FrameShards", "ShardJob", "ShardStream", "collect_shards", "read_index", "shard_file",
           "write_index", "write_shard"]
