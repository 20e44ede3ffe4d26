"""`autonav eval` for a topological agent's ``agent.pt``: ImageNav scores, node statistics, graph pictures.

Writes ``results.json`` (the same summary, per-band and per-episode layout as for the GRU agent, plus
``nodes``: mean and maximum nodes per episode), ``<stem>_spl_vs_distance.png`` and, for the first
``--maps`` episodes, ``<stem>_graphs/graph_<id>_<outcome>_<n>nodes.png`` (memory and attention on the map).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

from autonav.config import from_dict
from autonav.errors import CheckpointError, ConfigError
from autonav.episodes import BANDS, generate_episodes, load_episodes


def parse_max_nodes(text: str | None, max_steps: int) -> int | None:
    """``--max-nodes``: an integer >= 1, or ``inf`` (one slot per step: nothing is ever evicted)."""
    if text is None:
        return None
    if text.strip().lower() in ("inf", "none", "unbounded"):
        return max_steps + 1
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(f"--max-nodes: expected an integer >= 1 or 'inf', got {text!r}") from None
    if value < 1:
        raise ConfigError(f"--max-nodes: expected an integer >= 1 or 'inf', got {text!r}")
    return value


def parse_bands(text: str | None) -> list[str] | None:
    if text is None:
        return None
    bands = [b.strip() for b in text.split(",") if b.strip()]
    unknown = [b for b in bands if b not in BANDS]
    if unknown or not bands:
        raise ConfigError(f"--bands: unknown band {unknown[0] if unknown else text!r} (known: {','.join(BANDS)})")
    return bands


def run_topological_eval(args: argparse.Namespace, state: dict[str, Any]) -> int:
    from tqdm import tqdm

    from autonav.errors import ConfigError

    if getattr(args, "temperature", None) is not None:
        raise ConfigError("--temperature: only for GRU agents (a topological agent is argmax or --sampled)")
    args.deterministic = args.deterministic is not False  # argmax unless --sampled

    from autonav.retrain.evaluate import check_split, format_table, json_safe, scene_record, summarize
    from autonav.retrain.plots import plot_spl_vs_distance
    from autonav.search.config import SearchConfig
    from autonav.topological.checkpoint import load_topological_agent
    from autonav.topological.evaluate import (
        evaluate_topological,
        node_statistics,
        record_graph_episodes,
        with_capacity,
    )
    from autonav.topological.viz import save_graph_pictures
    from autonav.utils.checkpoint import atomic_write_json

    ckpt = load_topological_agent(args.checkpoint, state)
    try:
        config = from_dict(SearchConfig, ckpt.config)
    except ConfigError as err:
        raise CheckpointError(f"{args.checkpoint}: stored config is invalid ({err})") from None
    topo = config.topological
    agent = ckpt.agent
    capacity = parse_max_nodes(args.max_nodes, topo.task.max_steps)
    if capacity is not None:
        if not agent.use_memory:
            raise ConfigError("--max-nodes: the memory-less agent has no graph memory")
        agent = with_capacity(agent, capacity)
    bands = parse_bands(args.bands)
    if args.episodes_file is not None:
        episodes = load_episodes(args.episodes_file, sim_config=config.sim)
        episodes = episodes[: args.episodes] if args.episodes is not None else episodes
        check_split(episodes, args.split, args.episodes_file)
        if any(ep.goal_image_pose is None for ep in episodes):
            raise ConfigError(f"{args.episodes_file}: ImageNav needs goal_image_pose in every episode")
    else:
        episodes = generate_episodes(args.split, args.episodes or 100, seed=args.episode_seed,
                                     bands=list(bands or topo.task.bands), episodes_per_scene=args.episodes_per_scene,
                                     sim_config=config.sim, scene_offset=args.scene_offset)

    out = Path(args.out)
    start = time.perf_counter()
    with tqdm(total=len(episodes), desc=f"eval {args.split}", unit="ep", disable=args.no_progress) as bar:
        result = evaluate_topological(agent, episodes, topo, config.sim, deterministic=args.deterministic,
                                      workers=args.workers, seed=args.seed, split=args.split, progress=bar.update)
    seconds = time.perf_counter() - start
    report = summarize(result.records)
    nodes = node_statistics(result.records)
    label = f"{ckpt.vis_arch.to_string()} {'memory' if agent.use_memory else 'no memory'} ({ckpt.stage})"
    plot = plot_spl_vs_distance({label: result.records}, out.with_name(f"{out.stem}_spl_vs_distance.png"))
    pictures: list[Path] = []
    if args.maps > 0 and agent.use_memory:
        graphs = record_graph_episodes(agent, episodes[: args.maps], topo, config.sim, args.split,
                                       deterministic=args.deterministic)
        pictures = save_graph_pictures(graphs, out.with_name(f"{out.stem}_graphs"), config.sim,
                                       topo.task.success_distance)
    document = {
        "checkpoint": str(args.checkpoint), "agent": "topological", "memory": agent.use_memory,
        "arch_string": ckpt.vis_arch.to_string(),
        "loc_arch_string": ckpt.loc_arch.to_string() if ckpt.loc_arch else None, "stage": ckpt.stage,
        "max_nodes": agent.policy.capacity if agent.use_memory else 0, "threshold": agent.threshold,
        "split": args.split, "mode": "deterministic" if args.deterministic else "sampled", "seed": args.seed,
        "episodes_file": args.episodes_file, "episode_seed": args.episode_seed, "bands": bands or topo.task.bands,
        **scene_record(args, episodes),
        "num_episodes": len(episodes), "workers": args.workers, "seconds": round(seconds, 2),
        "load_average": [round(v, 2) for v in os.getloadavg()], **report, "nodes": nodes,
        "files": {"spl_vs_distance": str(plot), "graphs": [str(p) for p in pictures]},
    }
    atomic_write_json(out, json_safe(document))
    print(f"{label}: {len(episodes)} {args.split} ImageNav episodes, {document['mode']} actions, {seconds:.1f} s "
          f"with {args.workers} workers")
    print(format_table(report))
    if nodes:
        print(f"nodes per episode: mean {nodes['mean_nodes']:.1f}, max {nodes['max_nodes']:.0f} "
              f"(limit {document['max_nodes']}; {nodes['mean_steps']:.0f} steps on average)")
    print(f"results {out}\nplot    {plot}" + (f"\ngraphs  {out.with_name(f'{out.stem}_graphs')}" if pictures else ""))
    return 0


__all__ = ["parse_bands", "parse_max_nodes", "run_topological_eval"]
