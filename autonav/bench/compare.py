"""Agents x seeds x stages: encoders retrained alike, scored on unseen test scenes after each stage (the
seed's Table 1 on our world, and the measurement of the retrain protocol).

    python benchmarks/evidence/compare.py --config searches/quick.yaml --arch-s runs/quick/architecture.json \\
        [--arch-l runs/quick-l/architecture.json] [--agents baseline,blind,searched-S] [--seeds 3] \\
        [--episodes 100] [--workers 2] [--set KEY=VALUE ...] [--versus OTHER_OUT] [--out runs/compare] \\
        [--ray [ADDRESS]]

At one training budget (the config's ``auxiliary``, ``demos`` and ``retrain`` sections), for each of N seeds,
every agent goes through `autonav retrain`'s stages and is evaluated after BC, after DAgger and after PPO
on the same ``test`` episodes (actions as the config's ``retrain.temperature`` says: sampled by default,
seeded per episode; argmax at 0):

* SplitNet's baseline encoder (``S:c7-c3-c3-c3``);
* the searched S and L encoders (``--arch-s`` / ``--arch-l``, architecture JSONs from `autonav search`);
* one uniformly random architecture of each space (drawn with ``--random-seed``, the same for every seed);
* the blind agent (baseline architecture fed zeros: what navigation without vision achieves);
* random actions, untrained (the floor, Table 1's "Random").

``--arch NAME=ARCH`` adds a row of any architecture (a JSON or an arch string), e.g. the median random
architecture and the best of K by the supernet of a ranking study. ``--agents`` keeps only the named rows
(their slugs: ``baseline``, ``searched-S``, ``searched-L``, ``random-S``, ``random-L``, ``blind``,
``random-actions`` and each ``--arch`` NAME). ``--set KEY=VALUE`` overrides a config key
(dotted, YAML value) for a variant, e.g. ``--set retrain.prev_action=true``.

Writes ``table.md`` (Method | BC | PPO | MACs | Params | SPL | Success | SoftSPL, mean ± 95% CI over seeds),
``bars.png`` (SPL and Success after BC and after PPO), ``spl_vs_distance.png`` (after PPO, seeds pooled)
and ``results.json`` (the rows, and every episode's record per agent, stage and seed). Below the table: the
paired differences of SPL on the same episodes (DAgger - BC, PPO - DAgger and PPO - BC per agent; each
agent - blind and - baseline per stage; mean ± 95% CI over episodes, seeds pooled), with ``--versus
OTHER_OUT`` also this run's agents against another run's (a variant against its reference, read from
``OTHER_OUT/results.json``), and the wall time of each retrain stage. Every run lives in ``OUT/runs/<agent>/seed<k>`` and is resumed, and every evaluation
is cached, so an interrupted comparison continues where it stopped. Frames and demonstrations are shared
by all agents of a seed (``OUT/data/seed<k>``).

Each (agent, seed) pair is a trial (:mod:`autonav.utils.trials`) with its run folder as its output folder
(the random-architecture and random-action rows too, at their ``--random-seeds``);
first one data trial per seed collects that seed's frames and demonstrations, then the agent trials run,
and the table is assembled from the trial folders once all are done. Without ``--ray`` they run one after
another in this process; ``--ray`` runs them as tasks on a Ray started on this machine, ``--ray ADDRESS``
on that cluster (whose nodes must see ``--out``); a trial whose worker dies is retried (``--max-retries``)
and resumes from its folder. Both ways run the same code and print the same rows (the header's wall time
and load differ). Ray is the optional extra ``pip install autonav[ray]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.errors import AutonavError, ConfigError
from autonav.evaluation import RandomActions, evaluate
from autonav.metrics import aggregate, mean_ci95
from autonav.policy import IN_CHANNELS
from autonav.retrain.agent import load_agent
from autonav.utils.threads import EVAL_ENVS
from autonav.retrain.evaluate import (
    evaluate_agent,
    make_episodes,
    task_config,
)
from autonav.retrain.plots import plot_spl_vs_distance
from autonav.retrain.stages import Retrain, parse_stages, run_retrain
from autonav.experiment import ExperimentConfig, load_experiment_config
from autonav.search_space import (
    Architecture,
    architecture_to_dict,
    baseline_architecture,
    load_architecture,
    sample_architectures,
)
from autonav.utils.bench import run_main, write_report
from autonav.utils.checkpoint import atomic_write_json
from autonav.utils.json_data import json_safe
from autonav.utils.trials import (
    Trial,
    add_ray_arguments,
    check_ray,
    ray_session,
    run_trials,
)

METRICS = ("spl", "success", "soft_spl")
EVAL_STAGES = ("bc", "dagger", "ppo")


@dataclass(frozen=True)
class Entry:
    """One row group of the table: an architecture, trained (or not) one way."""

    slug: str
    label: str
    arch: Architecture | None
    blind: bool = False
    trained: bool = True


def entries(args: argparse.Namespace, size: tuple[int, int]) -> list[Entry]:
    """The agents of the table, in its row order (only ``--agents``' slugs when given)."""
    out = [Entry("baseline", "SplitNet baseline", baseline_architecture(IN_CHANNELS, size))]
    for space, path in (("S", args.arch_s), ("L", args.arch_l)):
        if path is not None:
            arch = load_architecture(path)
            out.append(Entry(f"searched-{space}", f"Auto-Navigator-{space} ({arch.to_string()})", arch))
    for item in getattr(args, "arch", None) or ():
        slug, arch = named_architecture(item, size)
        if slug in {e.slug for e in out}:
            raise ConfigError(f"--arch {item}: the row {slug!r} is already in the table; choose another name")
        out.append(Entry(slug, f"{slug} ({arch.to_string()})", arch))
    if not args.no_random:
        for space in ("S", "L"):
            indices = sample_architectures(space, 1, args.random_seed)[0]
            arch = Architecture.from_indices(space, indices, IN_CHANNELS, size)
            out.append(Entry(f"random-{space}", f"random {space} ({arch.to_string()})", arch))
    if not args.no_blind:
        out.append(Entry("blind", "blind (baseline, zero input)", baseline_architecture(IN_CHANNELS, size),
                         blind=True))
    out.append(Entry("random-actions", "random actions", None, trained=False))
    if args.agents is None:
        return out
    wanted = [a.strip() for a in args.agents.split(",") if a.strip()]
    known = {e.slug for e in out}
    missing = [a for a in wanted if a not in known]
    if missing or not wanted:
        raise ConfigError(f"--agents: unknown or unavailable agent {missing[0] if missing else args.agents!r} "
                          f"(here: {', '.join(sorted(known))}; searched-S / -L need --arch-s / --arch-l)")
    return [e for e in out if e.slug in wanted]


def named_architecture(item: str, size: tuple[int, int]) -> tuple[str, Architecture]:
    """``--arch NAME=WHAT``: a table row called NAME whose architecture is an architecture JSON (a path, e.g.
    ``searches/found/pointnav-s-seed0.json``) or an arch string (``S:c5-c1-c3-p3``)."""
    name, sep, what = item.partition("=")
    if not sep or not name or not what or not all(c.isalnum() or c in "-_" for c in name):
        raise ConfigError(f"--arch {item!r}: expected NAME=ARCH (NAME of letters, digits, - and _; ARCH an "
                          "architecture JSON or a string such as S:c5-c1-c3-p3)")
    path = Path(what)
    if path.suffix == ".json":
        if not path.is_file():
            raise ConfigError(f"--arch {name}: {path} does not exist")
        return name, load_architecture(path)  # an image size other than the config's is refused by the retrain
    return name, Architecture.from_string(what, IN_CHANNELS, size)


def _evaluate_cached(path: Path, run: Any, key: dict[str, Any]) -> list[dict[str, Any]]:
    """Records of one evaluation, from ``path`` if it was made with the same ``key``."""
    if path.is_file():
        cached = json.loads(path.read_text())
        if cached.get("key") == key:
            return cached["episodes"]
    records = [r.as_dict() for r in run().records]
    atomic_write_json(path, json_safe({"key": key, "episodes": records}))
    return records


def _read_cached(path: Path, key: dict[str, Any]) -> list[dict[str, Any]]:
    """Records of an evaluation a trial wrote (``_evaluate_cached``), or an error when missing or stale."""
    cached = json.loads(path.read_text()) if path.is_file() else None
    if cached is None or cached.get("key") != key:
        raise AutonavError(f"{path}: no evaluation made with {key} (the trial did not finish; rerun to resume)")
    return cached["episodes"]


def _eval_key(config: ExperimentConfig, episodes: list, args: argparse.Namespace) -> dict[str, Any]:
    return {"episodes": len(episodes), "episode_seed": args.episode_seed, "split": "test",
            "temperature": config.retrain.temperature}


@dataclass(frozen=True)
class Job:
    """What one trial does: collect a seed's data (``entry`` is the agent whose stages need it), or train
    and evaluate ``entry`` at ``seed``."""

    kind: str  # "data" or "agent"
    entry: Entry
    seed: int
    config: ExperimentConfig
    episodes: list
    args: argparse.Namespace


def _run_dir(args: argparse.Namespace, entry: Entry, seed: int) -> Path:
    return args.out / "runs" / entry.slug / f"seed{seed}"


def retrain_timed(arch: Architecture, config: ExperimentConfig, run_dir: Path, blind: bool, data_dir: Path,
                  progress: bool) -> dict[str, float]:
    """`autonav retrain` stage by stage (each resumes), adding the wall time of the stages run now to
    ``run_dir/timing.json``; the stages' results are those of one call with all of them."""
    timing_path = run_dir / "timing.json"
    timing: dict[str, float] = json.loads(timing_path.read_text()) if timing_path.is_file() else {}
    for stage in parse_stages(None, blind=blind):
        started = time.perf_counter()
        outcome = run_retrain(arch, config, run_dir, stages=[stage], blind=blind, data_dir=data_dir, resume=True,
                              progress=progress)
        if stage in outcome.stages_run:
            timing[stage] = timing.get(stage, 0.0) + time.perf_counter() - started
            atomic_write_json(timing_path, timing)
    return timing


def run_trial(trial: Trial) -> None:
    """One trial, in this process or a Ray worker: its results go to ``trial.out`` (read by :func:`read_entry`)."""
    torch.set_num_threads(1)
    job: Job = trial.args
    args, entry, seed = job.args, job.entry, job.seed
    cfg = dataclasses.replace(job.config, seed=seed)
    if job.kind == "data":
        Retrain(entry.arch, cfg, _run_dir(args, entry, seed), blind=entry.blind, data_dir=trial.out,
                progress=not args.no_progress).collect_data()
        return
    task = task_config(cfg.sim, cfg.retrain)
    key = _eval_key(cfg, job.episodes, args)
    run_dir = trial.out
    if not entry.trained:
        _evaluate_cached(run_dir / "eval.json", lambda: evaluate(RandomActions(seed), job.episodes, "pointnav", task,
                                                                 split="test", num_workers=args.workers), key)
        return
    started = time.perf_counter()
    retrain_timed(entry.arch, cfg, run_dir, entry.blind, args.out / "data" / f"seed{seed}", not args.no_progress)
    print(f"  {entry.slug} seed {seed}: trained in {time.perf_counter() - started:.0f} s", flush=True)
    for stage in EVAL_STAGES:
        if not (run_dir / stage / "agent.pt").is_file():  # a config without that stage
            continue
        agent = load_agent(run_dir / stage / "agent.pt")
        _evaluate_cached(run_dir / f"eval_{stage}.json", lambda a=agent: evaluate_agent(
            a, job.episodes, task, temperature=cfg.retrain.temperature, workers=args.workers, envs=EVAL_ENVS,
            split="test"), key)


def read_entry(entry: Entry, config: ExperimentConfig, seeds: list[int], episodes: list, args: argparse.Namespace
               ) -> dict[str, dict[int, list[dict[str, Any]]]]:
    """Per-seed records per stage of ``entry``, read from its finished trial folders."""
    key = _eval_key(config, episodes, args)
    stages: dict[str, dict[int, list[dict[str, Any]]]] = {}
    for seed in seeds:
        run_dir = _run_dir(args, entry, seed)
        if not entry.trained:
            stages.setdefault("none", {})[seed] = _read_cached(run_dir / "eval.json", key)
            continue
        for stage in EVAL_STAGES:
            if (run_dir / stage / "agent.pt").is_file():
                stages.setdefault(stage, {})[seed] = _read_cached(run_dir / f"eval_{stage}.json", key)
    return stages


def summarize_entry(entry: Entry, stages: dict[str, dict[int, list[dict[str, Any]]]]) -> list[dict[str, Any]]:
    """Table rows of one entry: per stage, mean ± CI over seeds of each seed's mean, plus pooled episodes."""
    record = architecture_to_dict(entry.arch) if entry.arch is not None else None
    rows = []
    dagger = "dagger" in stages
    for stage, per_seed in stages.items():
        seed_means = {m: [float(np.mean([r[m] for r in recs])) for recs in per_seed.values()] for m in METRICS}
        pooled = aggregate([r for recs in per_seed.values() for r in recs])
        rows.append({
            "slug": entry.slug, "method": entry.label, "stage": stage,
            "bc": stage in EVAL_STAGES, "dagger": stage == "dagger" or (stage == "ppo" and dagger),
            "ppo": stage == "ppo",
            "params": record["params"] if record else None, "macs": record["macs"] if record else None,
            "seeds": len(per_seed), "over_seeds": {m: mean_ci95(v) for m, v in seed_means.items()},
            "pooled": {m: pooled[m] for m in METRICS},
        })
    return rows


def _cell(stats: dict[str, float]) -> str:
    mean, ci = 100 * stats["mean"], stats["ci95"]
    return f"{mean:.1f}" if ci is None or np.isnan(ci) else f"{mean:.1f} ± {100 * ci:.1f}"


def markdown(rows: list[dict[str, Any]], header: str, pairs: Sequence[str] = (), timing: str = "") -> str:
    """The table, its note, the paired differences (``pairs``: rows of :func:`paired_rows`) and ``timing``."""
    lines = [header, "", "| Method | BC | DAgger | PPO | MACs | Params | Seeds | SPL (%) | Success (%) | SoftSPL (%) |",
             "| --- | :-: | :-: | :-: | --: | --: | --: | --: | --: | --: |"]
    for r in rows:
        macs = f"{r['macs'] / 1e6:.2f}M" if r["macs"] is not None else "-"
        params = f"{r['params'] / 1e6:.3f}M" if r["params"] is not None else "-"
        s = r["over_seeds"] if r["seeds"] > 1 else r["pooled"]
        lines.append(f"| {r['method']} | {'✓' if r['bc'] else ''} | {'✓' if r.get('dagger') else ''} | "
                     f"{'✓' if r['ppo'] else ''} | {macs} | {params} | "
                     f"{r['seeds']} | "
                     f"{_cell(s['spl'])} | {_cell(s['success'])} | {_cell(s['soft_spl'])} |")
    note = ("Mean ± 95% CI (Student t) over seeds of each seed's mean over the episodes (with one seed: over "
            "the episodes). MACs and params of the conv encoder at the run's image size (as the seed's Table 1 "
            "counts them).")
    lines += ["", note]
    if pairs:
        lines += ["", "| Paired difference (SPL, same episodes) | Episodes | Mean ± 95% CI |", "| --- | --: | --: |",
                  *pairs]
    if timing:
        lines += ["", timing]
    return "\n".join(lines) + "\n"


Results = dict[str, dict[str, dict[int, list[dict[str, Any]]]]]
"""Per agent slug, per stage, per seed: the episode records (what ``--versus`` reads from ``results.json``)."""


def paired(a: dict[int, list[dict]], b: dict[int, list[dict]], metric: str = "spl") -> list[float]:
    """Per-episode differences ``a - b`` over the seeds both have (same episodes, same order)."""
    out: list[float] = []
    for seed in sorted(set(a) & set(b)):
        out.extend(float(x[metric]) - float(y[metric]) for x, y in zip(a[seed], b[seed], strict=True))
    return out


def _diff_row(name: str, diff: list[float]) -> str:
    stats = mean_ci95(diff)
    ci = "" if np.isnan(stats["ci95"]) else f" ± {stats['ci95']:.3f}"
    return f"| {name} | {len(diff)} | {stats['mean']:.3f}{ci} |"


def paired_rows(results: Results) -> list[str]:
    """The paired SPL differences on the same episodes: later stage - earlier per agent; each agent - blind
    and - baseline per stage (mean ± 95% CI over episodes, seeds pooled)."""
    rows = []
    for agent, stages in results.items():
        for later, earlier in (("dagger", "bc"), ("ppo", "dagger"), ("ppo", "bc")):
            if later in stages and earlier in stages:
                rows.append(_diff_row(f"{agent}: {later} - {earlier}", paired(stages[later], stages[earlier])))
    for other in [a for a in results if a not in ("blind", "random-actions")]:
        for versus in ("blind", "baseline"):
            if versus == other or versus not in results:
                continue
            for stage in EVAL_STAGES:
                if stage in results[other] and stage in results[versus]:
                    rows.append(_diff_row(f"{other} - {versus} after {stage}",
                                          paired(results[other][stage], results[versus][stage])))
    return rows


def read_versus(other_out: Path) -> Results:
    """The per-episode records of another run (``OTHER_OUT/results.json``), to pair this run's with."""
    path = other_out / "results.json"
    if not path.is_file():
        raise ConfigError(f"{path}: --versus needs a finished compare run there")
    other = json.loads(path.read_text()).get("results")
    if not isinstance(other, dict):
        raise ConfigError(f"{path}: no per-episode results to pair with (made by another script?)")
    return {agent: {stage: {int(k): v for k, v in per_seed.items()} for stage, per_seed in stages.items()}
            for agent, stages in other.items()}


def versus_rows(results: Results, other: Results, other_out: Path) -> list[str]:
    """Rows "this run - OTHER_OUT" per agent and stage, paired over the seeds and episodes both have."""
    rows = []
    for agent, stages in results.items():
        for stage, per_seed in stages.items():
            theirs = other.get(agent, {}).get(stage, {})
            for seed in set(per_seed) & set(theirs):
                if [r["episode_id"] for r in per_seed[seed]] != [r["episode_id"] for r in theirs[seed]]:
                    raise ConfigError(f"{other_out}: {agent} seed {seed} was scored on other episodes; pass the "
                                      "same --episodes and --episode-seed")
            diff = paired(per_seed, theirs)
            if diff:
                rows.append(_diff_row(f"{agent} after {stage}: this run - {other_out}", diff))
    return rows


def timing_line(timings: dict[str, dict[int, dict[str, float]]]) -> str:
    """Mean wall time of each retrain stage over the seeds, per agent (a line, not a table row: it varies)."""
    parts = []
    for agent, per_seed in timings.items():
        stages = list(dict.fromkeys(s for t in per_seed.values() for s in t))
        if stages:
            parts.append(f"{agent}: " + ", ".join(
                f"{s} {np.mean([t[s] for t in per_seed.values() if s in t]):.0f}" for s in stages))
    return "Retrain stage wall time (s, mean over the seeds that ran it here): " + ("; ".join(parts) or "-") + "."


def plot_bars(rows: list[dict[str, Any]], path: Path) -> Path:
    """SPL and Success per method, one bar after BC and one after PPO, with 95% CI over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 1.4 * len(methods) + 2), 4.2), dpi=110)
    width = 0.27
    for ax, metric in zip(axes, ("spl", "success")):
        for k, (stage, colour) in enumerate((("bc", "#a9c6e8"), ("dagger", "#5b8fc9"), ("ppo", "#1f4f8e"),
                                             ("none", "#999999"))):
            xs, ys, errs = [], [], []
            for i, method in enumerate(methods):
                row = next((r for r in rows if r["method"] == method and r["stage"] == stage), None)
                if row is None:
                    continue
                stats = (row["over_seeds"] if row["seeds"] > 1 else row["pooled"])[metric]
                xs.append(i + (k - 1) * width if stage != "none" else i)
                ys.append(100 * stats["mean"])
                errs.append(0.0 if stats["ci95"] is None or np.isnan(stats["ci95"]) else 100 * stats["ci95"])
            if xs:
                ax.bar(xs, ys, width, yerr=errs, capsize=3, color=colour,
                       label={"bc": "after BC", "dagger": "after DAgger", "ppo": "after PPO",
                              "none": "untrained"}[stage])
        ax.set_xticks(range(len(methods)))
        ax.set_xticklabels([m.split(" (")[0] for m in methods], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(f"{metric.upper() if metric == 'spl' else 'Success'} (%) on test scenes")
        ax.set_ylim(0, 100)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None, trial_fn: Callable[[Trial], None] = run_trial) -> int:
    """The command; ``trial_fn`` runs each trial (:func:`run_trial`, or a wrapper of it: benchmarks/tools/ray_fault.py
    records which worker process runs which trial)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path("searches/quick.yaml"), help="search YAML (budget)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key (dotted; YAML value); repeatable")
    parser.add_argument("--agents", default=None, metavar="SLUGS",
                        help="comma-separated rows to run (default: all; e.g. baseline,blind,searched-S)")
    parser.add_argument("--arch-s", type=Path, default=None, help="searched architecture of space S")
    parser.add_argument("--arch-l", type=Path, default=None, help="searched architecture of space L")
    parser.add_argument("--arch", action="append", default=[], metavar="NAME=ARCH",
                        help="one more row: an architecture JSON or string under a name of its own, e.g. "
                             "median-random=S:c5-c1-c3-p3 (repeatable)")
    parser.add_argument("--seeds", type=int, default=3, help="training seeds per agent (default 3)")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds are first-seed .. first-seed+N-1")
    parser.add_argument("--random-seeds", type=int, default=None,
                        help="training seeds of the random-architecture rows (default: --seeds); the first ones")
    parser.add_argument("--episodes", type=int, default=100, help="test episodes (default 100)")
    parser.add_argument("--episode-seed", type=int, default=0, help="seed of the test episodes")
    parser.add_argument("--random-seed", type=int, default=0, help="seed of the random architectures")
    parser.add_argument("--workers", type=int, default=2, help="evaluation worker processes")
    parser.add_argument("--no-random", action="store_true", help="leave out the random architectures")
    parser.add_argument("--no-blind", action="store_true", help="leave out the blind agent")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--out", type=Path, default=Path("runs/compare"))
    parser.add_argument("--versus", type=Path, default=None, metavar="OTHER_OUT",
                        help="also the paired differences against another compare run's results.json")
    add_ray_arguments(parser, "the (agent, seed) trials")
    args = parser.parse_args(argv)
    args.out = args.out.resolve()  # Ray workers may start elsewhere
    torch.set_num_threads(1)
    return run_main("compare", lambda a: _run(a, trial_fn), args)


def _run(args: argparse.Namespace, trial_fn: Callable[[Trial], None]) -> int:
    started = time.perf_counter()
    check_ray(args.ray)  # a missing Ray or an unreachable address stops the run before any work
    other = read_versus(args.versus) if args.versus is not None else None  # before any work, too
    config = load_experiment_config(args.config, args.overrides)
    size = (config.sim.height, config.sim.width)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    args.out.mkdir(parents=True, exist_ok=True)
    episodes = make_episodes("test", args.episodes, args.episode_seed, config.sim)
    rows, records_after, results, timings = [], {}, {}, {}
    agents = entries(args, size)

    def seeds_of(entry: Entry) -> list[int]:
        return seeds[: args.random_seeds] if entry.slug.startswith("random-") and args.random_seeds else seeds

    trained = [e for e in agents if e.trained]
    data = [Trial(f"data/seed{seed}", args.out / "data" / f"seed{seed}", Job("data", trained[0], seed, config,
                                                                             episodes, args))
            for seed in sorted({s for e in trained for s in seeds_of(e)})] if trained else []
    jobs = [Trial(f"{e.slug}/seed{seed}", _run_dir(args, e, seed), Job("agent", e, seed, config, episodes, args))
            for e in agents for seed in seeds_of(e)]
    where = "sequentially" if args.ray is None else f"on Ray ({args.ray})"
    print(f"{len(data)} data trial(s), then {len(jobs)} (agent, seed) trial(s), {where}", flush=True)
    with ray_session(args.ray):  # one Ray for both waves (nothing without --ray)
        run_trials(data, trial_fn, args.ray, args.max_retries, cpus_per_trial=args.trial_cpus)
        run_trials(jobs, trial_fn, args.ray, args.max_retries, cpus_per_trial=args.trial_cpus)
    for entry in agents:
        stages = read_entry(entry, config, seeds_of(entry), episodes, args)
        rows.extend(summarize_entry(entry, stages))
        results[entry.slug] = stages
        timings[entry.slug] = {seed: json.loads(path.read_text()) for seed in seeds_of(entry)
                               if (path := _run_dir(args, entry, seed) / "timing.json").is_file()}
        final = stages.get("ppo") or stages.get("none") or {}
        records_after[entry.label.split(" (")[0]] = [r for recs in final.values() for r in recs]
    load = [round(v, 2) for v in os.getloadavg()]
    retrain = config.retrain
    aux_iters = retrain.aux_iterations or config.auxiliary.iterations
    variant = f"; {', '.join(args.overrides)}" if args.overrides else ""
    header = (f"# Table 1 on the embedded world ({args.config}{variant})\n\n"
              f"{len(episodes)} `test` episodes (unseen scenes), {_actions(retrain.temperature)}, "
              f"{retrain.max_steps}-step cap; {len(seeds)} seed(s) {seeds}"
              f"{f' ({args.random_seeds} for the random architectures and random actions)' if args.random_seeds else ''}; "
              f"{size[0]}x{size[1]} RGB-D; budget: {aux_iters} auxiliary steps, {config.demos.episodes} demonstrations, "
              f"{retrain.bc.iterations} BC updates, {retrain.dagger.rounds} DAgger rounds of {retrain.dagger.episodes} "
              f"episodes, {retrain.ppo.total_steps} PPO env steps. "
              f"Wall time {time.perf_counter() - started:.0f} s, load average {load}.")
    pairs = paired_rows(results) + (versus_rows(results, other, args.versus) if other is not None else [])
    table = markdown(rows, header, pairs, timing_line(timings))
    bars = plot_bars(rows, args.out / "bars.png")
    curve = plot_spl_vs_distance(records_after, args.out / "spl_vs_distance.png",
                                 title="SPL vs. geodesic distance on test scenes (after PPO)")
    print(table)
    write_report(args.out, table, {"config": str(args.config), "overrides": args.overrides, "seeds": seeds,
                                   "episodes": len(episodes), "rows": rows, "timings": timings, "results": results,
                                   "load_average": load}, also=(bars, curve))
    return 0


def _actions(temperature: float) -> str:
    return "argmax actions" if temperature == 0 else f"actions sampled at temperature {temperature:g}"
