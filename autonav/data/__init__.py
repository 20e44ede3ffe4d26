"""Generic on-disk stores of per-frame arrays (auxiliary frames now, demonstrations later)."""

from autonav.data.shards import (
    INDEX_NAME,
    FrameShards,
    ShardStream,
    read_index,
    write_index,
    write_shard,
)

__all__ = ["INDEX_NAME", "FrameShards", "ShardStream", "read_index", "write_index", "write_shard"]
