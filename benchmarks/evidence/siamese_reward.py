"""Evidence for the siamese-reward agent (issue 30, seed siamese-reward-mapless-navigation), on unseen scenes.

    python benchmarks/evidence/siamese_reward.py --config searches/siamese-reward.yaml --seeds 0,1,2 \\
        --test-scenes 20 --test-episodes 200 --out runs/siamese-reward
    python benchmarks/evidence/siamese_reward.py --seeds 0 --test-scenes 4 --test-episodes 24 \\
        --set siamese.dqn.steps=3000 --few-shot 11,45,89 --out runs/siamese-small      # a smoke-sized run

For each seed it trains, with `autonav retrain --agent siamese-reward`'s own stages, the learned-reward agent
(``OUT/seed<k>/learned``: scnn -> dqn) and the oracle-reward agent (``OUT/seed<k>/oracle``: the same DQN on
``1 / geodesic``), then measures on ``test`` scenes, none of which any training saw:

* **dissimilarity against geodesic distance** (the seed's Fig. 12): probe views at 0-5 m from a goal pose,
  each looking at what the goal picture shows; Spearman rho of the SCNN's d̂ against the geodesic distance
  (target >= 0.7), a scatter plot ``OUT/fig12_dissimilarity.png``; also rho over same-scene pairs of any
  heading within 5 m;
* **the threshold sweep** (the seed's Table 4): accuracy of "same place iff d̂ < t" for t = 0.1 .. 1.0 on
  balanced test pairs labelled by the simulator (chance: 50%);
* **the few-shot curve**: rho and accuracy of SCNNs trained on the first n images of one train image set,
  n in ``--few-shot`` (89, the seed's size, included), and the size from which rho stops improving
  (``OUT/few_shot.png``);
* **navigation**: Success and SPL (95% CIs: Wilson's for success, Student's t for SPL, over all seeds'
  episodes) of the learned-reward DQN, the oracle-reward DQN and uniformly random actions on the same
  1-3 m image-goal test episodes; the targets are learned >= 0.8 x oracle success and both above random
  with CIs apart.

Every training resumes in its folder and every evaluation is cached (rerun the same command to continue).
The test episodes are kept in ``OUT/test_episodes.json.gz``, so `autonav eval --checkpoint
OUT/seed<k>/learned/agent.pt --episodes-file OUT/test_episodes.json.gz` scores an agent on the same set.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.envs.task import TaskSpec
from autonav.episodes import save_episodes
from autonav.errors import ConfigError
from autonav.evaluation import RandomActions, evaluate
from autonav.experiment import ExperimentConfig, load_experiment_config
from autonav.metrics import aggregate, mean_ci95
from autonav.search_space import baseline_architecture, load_architecture, save_architecture
from autonav.siamese.agent import load_siamese_agent
from autonav.siamese.config import ImageSetConfig
from autonav.siamese.episodes import short_episodes
from autonav.siamese.images import ImageSet, balanced_pairs, collect_image_set, probe_pairs
from autonav.siamese.networks import build_scnn
from autonav.siamese.scnn import (NEAR, THRESHOLDS, ScnnTrainer, load_scnn, near_pairs, network_input,
                                  pair_distances, save_scnn, spearman, threshold_sweep)
from autonav.siamese.stages import SiameseRetrain
from autonav.utils.bench import run_main, write_report
from autonav.utils.checkpoint import atomic_write_json
from autonav.utils.json_data import json_safe

PLATEAU = 0.02
"""The few-shot curve has stopped improving at the smallest size whose mean rho is within this of the best."""


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="searches/siamese-reward.yaml", help="experiment YAML with siamese:")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key (dotted, YAML value), e.g. siamese.dqn.steps=3000; repeatable")
    parser.add_argument("--arch", default=None,
                        help="architecture JSON for backbones set to 'arch' (default: SplitNet)")
    parser.add_argument("--seeds", default="0", help="comma-separated run seeds (default 0)")
    parser.add_argument("--test-scenes", type=int, default=20, help="unseen test scenes (default 20)")
    parser.add_argument("--test-episodes", type=int, default=200, help="1-3 m test episodes over them (default 200)")
    parser.add_argument("--test-images", type=int, default=8, help="test images per scene for the sweep (default 8)")
    parser.add_argument("--probe-goals", type=int, default=3, help="Fig. 12 goal poses per test scene (default 3)")
    parser.add_argument("--probe-views", type=int, default=12, help="probe views per goal (default 12)")
    parser.add_argument("--few-shot", default="11,22,45,89,178,356", help="training-set sizes of the few-shot curve")
    parser.add_argument("--epsilon", type=float, default=None,
                        help="epsilon of the DQNs' actions on the test episodes (default: each agent's own, "
                             "chosen on its validation episodes)")
    parser.add_argument("--no-dqn", action="store_true", help="SCNN measurements only (no DQN training or episodes)")
    parser.add_argument("--workers", type=int, default=0, help="evaluation worker processes (default 0)")
    parser.add_argument("--out", type=Path, default=Path("runs/siamese-reward"))
    parser.add_argument("--no-progress", action="store_true")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    return run_main("siamese_reward", _run, parse_args(argv))


def _ints(text: str, name: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--{name}: expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 0:
        raise ConfigError(f"--{name}: expected non-negative integers, got {text!r}")
    return values


def _cached(path: Path, key: dict[str, Any], compute: Any) -> Any:
    """``compute()``'s JSON result, kept in ``path`` under ``key`` (recomputed when the key differs)."""
    if path.is_file():
        cached = json.loads(path.read_text())
        if cached.get("key") == json.loads(json.dumps(json_safe(key))):
            return cached["value"]
    started = time.perf_counter()
    value = compute()
    atomic_write_json(path, json_safe({"key": key, "value": value, "seconds": time.perf_counter() - started}))
    return value


# -- the SCNN's measurements ----------------------------------------------------------------------------------
def scnn_measures(net: Any, config: ExperimentConfig, test: ImageSet, probes: Any) -> dict[str, Any]:
    """Threshold sweep on balanced test pairs, rho on the probe pairs and on any-heading pairs within 5 m."""
    scnn, far = config.siamese.scnn, config.sim.far
    inputs = network_input(test, scnn.input, far)
    pairs, labels = balanced_pairs(test, scnn.labels, seed=0)
    sweep = threshold_sweep(pair_distances(net, inputs, pairs), labels)
    near = near_pairs(test)
    rho_any = spearman(pair_distances(net, inputs, near), test.geodesic[near[:, 0], near[:, 1]])
    goal_in, view_in = network_input(probes.goal, scnn.input, far), network_input(probes.views, scnn.input, far)
    probe_pairs_ = np.stack([np.arange(len(probes.views)), probes.goal_index], axis=1)
    d_probe = pair_distances(net, view_in, probe_pairs_, other=goal_in)
    keep = probes.geodesic <= NEAR
    best = max(sweep, key=lambda t: sweep[t])
    return {"sweep": sweep, "best_threshold": float(best), "best_accuracy": sweep[best],
            "accuracy_at_config": sweep.get(f"{config.siamese.reward.threshold:.1f}"),
            "rho_probe": spearman(d_probe[keep], probes.geodesic[keep]), "rho_any_heading": rho_any,
            "pairs": {"sweep": int(len(pairs)), "similar": int((labels == 0).sum()), "probe": int(keep.sum()),
                      "any_heading": int(len(near))},
            "probe_points": {"geodesic": probes.geodesic[keep].tolist(), "dissimilarity": d_probe[keep].tolist()}}


def few_shot_scnn(config: ExperimentConfig, pool: ImageSet, n: int, seed: int, out: Path, progress: bool) -> Any:
    """The SCNN of the run's spec trained on the first ``n`` images of ``pool`` (cached in ``out``)."""
    path = out / "scnn.pt"
    if path.is_file():
        return load_scnn(path)[0]
    retrain = SiameseRetrain(baseline_architecture(4, (config.sim.height, config.sim.width)), config, out)
    assert retrain.scnn_spec is not None
    torch.manual_seed(seed)
    net = build_scnn(retrain.scnn_spec)
    ScnnTrainer(net, pool.head(n), config.siamese.scnn, config.sim.far, seed, out, progress=progress).run()
    save_scnn(path, net, retrain.scnn_spec, {"images": n, "seed": seed})
    return net.eval()


def plateau(sizes: list[int], rhos: list[float]) -> int | None:
    """The smallest size whose rho is within :data:`PLATEAU` of the best (None if every rho is NaN)."""
    finite = [(n, r) for n, r in zip(sizes, rhos) if math.isfinite(r)]
    if not finite:
        return None
    top = max(r for _, r in finite)
    return min(n for n, r in finite if r >= top - PLATEAU)


# -- navigation ---------------------------------------------------------------------------------------------
def retrain_agent(arch: Any, config: ExperimentConfig, out: Path, oracle: bool, progress: bool) -> Any:
    """Run (or finish) the kind's own retrain in ``out``; the trained agent."""
    retrain = SiameseRetrain(arch, config, out, oracle=oracle, progress=progress)
    retrain.staged_run().run(None, resume=True)
    return load_siamese_agent(out / "agent.pt")


def navigation_rows(rows: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Success and SPL (mean, 95% CI) per policy over all its episodes, and the issue's two checks."""
    table = {name: {k: v for k, v in aggregate(r).items() if k in ("success", "spl", "soft_spl")}
             for name, r in rows.items()}
    out: dict[str, Any] = {"policies": table}
    if {"learned", "oracle", "random"} <= set(table):
        learned, oracle, rand = (table[k]["success"] for k in ("learned", "oracle", "random"))
        out["success_ratio_learned_to_oracle"] = learned["mean"] / oracle["mean"] if oracle["mean"] > 0 else None
        out["learned_above_random_cis_apart"] = bool(learned["low"] > rand["high"])
        out["oracle_above_random_cis_apart"] = bool(oracle["low"] > rand["high"])
    return out


# -- the run --------------------------------------------------------------------------------------------------
def _run(args: argparse.Namespace) -> int:
    torch.set_num_threads(1)
    seeds, sizes = _ints(args.seeds, "seeds"), sorted(set(_ints(args.few_shot, "few-shot")))
    if min(sizes, default=2) < 2 or args.test_scenes < 1 or args.test_episodes < 1 or args.workers < 0:
        raise ConfigError("--few-shot sizes >= 2, --test-scenes and --test-episodes >= 1, --workers >= 0")
    base = load_experiment_config(args.config, args.set)
    sim = base.sim
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    arch = load_architecture(args.arch) if args.arch else baseline_architecture(4, (sim.height, sim.width))
    save_architecture(arch, out / "arch.json", feature_dim=base.encoder.feature_dim)
    settings = base.siamese
    progress = not args.no_progress
    print(f"test data: {args.test_scenes} test scenes", flush=True)
    test = collect_image_set(ImageSetConfig(images=args.test_images * args.test_scenes, scenes=args.test_scenes,
                                            group_size=args.test_images, split="test",
                                            group_radius=settings.scnn.images.group_radius,
                                            yaw_spread=settings.scnn.images.yaw_spread),
                             sim, seed=12345, depth_tolerance=settings.scnn.labels.depth_tolerance)
    probes = probe_pairs("test", args.test_scenes, args.probe_goals, args.probe_views, NEAR, sim, seed=12345)
    task = settings.task
    episodes = short_episodes("test", args.test_episodes, 12345, task.min_distance, task.max_distance,
                              max(1, math.ceil(args.test_episodes / args.test_scenes)), sim, prefix="test-")
    save_episodes(out / "test_episodes.json.gz", episodes)  # `autonav eval --episodes-file` scores on the same set
    per_seed: dict[int, dict[str, Any]] = {}
    nav: dict[str, list[dict[str, Any]]] = {"learned": [], "oracle": [], "random": []}
    timings: dict[str, float] = {}
    for seed in seeds:
        config = dataclasses.replace(base, seed=seed)
        folder = out / f"seed{seed}"
        record: dict[str, Any] = {}
        started = time.perf_counter()
        learned = retrain_agent(arch, config, folder / "learned", oracle=False, progress=progress) \
            if not args.no_dqn else None
        if args.no_dqn:  # the scnn stage alone
            SiameseRetrain(arch, config, folder / "learned", progress=progress).staged_run().run(["scnn"], resume=True)
        timings[f"seed{seed}/learned"] = time.perf_counter() - started
        net = load_scnn(folder / "learned" / "scnn" / "scnn.pt")[0]
        record["scnn"] = _cached(folder / "scnn_measures.json", {"test": args.test_scenes, "images": args.test_images,
                                                                  "probe": [args.probe_goals, args.probe_views]},
                                 lambda: scnn_measures(net, config, test, probes))
        started = time.perf_counter()
        pool_cfg = dataclasses.replace(settings.scnn.images, images=max(sizes))
        pool_path = folder / "few_shot" / "images.npz"
        if pool_path.is_file():
            pool = ImageSet.load(pool_path)
        else:
            pool = collect_image_set(pool_cfg, sim, seed, settings.scnn.labels.depth_tolerance)
            pool_path.parent.mkdir(parents=True, exist_ok=True)
            pool.save(pool_path)
        curve = {}
        for n in sizes:
            scnn_n = few_shot_scnn(config, pool, n, seed, folder / "few_shot" / f"n{n}", progress)
            m = _cached(folder / "few_shot" / f"n{n}" / "measures.json", {"test": args.test_scenes, "n": n},
                        lambda: scnn_measures(scnn_n, config, test, probes))
            curve[str(n)] = {"rho_probe": m["rho_probe"], "rho_any_heading": m["rho_any_heading"],
                             "accuracy_at_config": m["accuracy_at_config"], "best_accuracy": m["best_accuracy"]}
        record["few_shot"] = curve
        timings[f"seed{seed}/few_shot"] = time.perf_counter() - started
        if not args.no_dqn:
            started = time.perf_counter()
            oracle = retrain_agent(arch, config, folder / "oracle", oracle=True, progress=progress)
            timings[f"seed{seed}/oracle"] = time.perf_counter() - started
            env = TaskSpec.parse(learned.task, "agent.pt").env_config()
            epsilons = {"learned": learned.epsilon if args.epsilon is None else args.epsilon,
                        "oracle": oracle.epsilon if args.epsilon is None else args.epsilon, "random": 1.0}
            policies = {"learned": learned.policy(epsilons["learned"]), "oracle": oracle.policy(epsilons["oracle"]),
                        "random": RandomActions(seed)}
            for name, policy in policies.items():
                key = {"episodes": args.test_episodes, "scenes": args.test_scenes, "epsilon": epsilons[name]}
                rows = _cached(folder / f"eval_{name}.json", key, lambda p=policy: [
                    r.as_dict() for r in evaluate(p, episodes, "imagenav", env, split="test",
                                                  num_workers=args.workers).records])
                nav[name] += rows
            record["navigation"] = {**navigation_rows({k: v[-len(episodes):] for k, v in nav.items()}),
                                    "epsilon": epsilons}
        per_seed[seed] = record

    results = summarise(per_seed, sizes, nav if not args.no_dqn else None)
    results.update(config=args.config, overrides=args.set, seeds=seeds, test_scenes=args.test_scenes,
                   test_episodes=len(episodes), few_shot_sizes=sizes, seconds=timings, per_seed=per_seed)
    plots = [fig12(per_seed, out / "fig12_dissimilarity.png"), few_shot_plot(results["few_shot"], out / "few_shot.png")]
    write_report(out, table(results), results, also=plots)
    return 0


def summarise(per_seed: dict[int, dict[str, Any]], sizes: list[int], nav: dict[str, list] | None) -> dict[str, Any]:
    """Means over seeds (with 95% CIs) of the SCNN's figures, the few-shot curve and the pooled navigation."""
    seeds = list(per_seed)

    def over(get: Any) -> dict[str, float]:
        values = [get(per_seed[s]) for s in seeds]
        return mean_ci95([v for v in values if v is not None and math.isfinite(v)])

    scnn = {"rho_probe": over(lambda r: r["scnn"]["rho_probe"]),
            "rho_any_heading": over(lambda r: r["scnn"]["rho_any_heading"]),
            "sweep": {f"{t:.1f}": over(lambda r, t=t: r["scnn"]["sweep"][f"{t:.1f}"]) for t in THRESHOLDS}}
    curve = {str(n): {k: over(lambda r, n=n, k=k: r["few_shot"][str(n)][k])
                      for k in ("rho_probe", "accuracy_at_config", "best_accuracy")} for n in sizes}
    rhos = [curve[str(n)]["rho_probe"]["mean"] for n in sizes]
    out: dict[str, Any] = {"scnn": scnn, "few_shot": curve, "rho_plateau_images": plateau(sizes, rhos)}
    if nav is not None:
        out["navigation"] = navigation_rows(nav)
    return out


def fig12(per_seed: dict[int, dict[str, Any]], path: Path) -> Path:
    """The Fig. 12 analogue: d̂ against geodesic distance of the probe pairs, one colour per seed, binned means."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for seed, record in per_seed.items():
        g = np.asarray(record["scnn"]["probe_points"]["geodesic"])
        d = np.asarray(record["scnn"]["probe_points"]["dissimilarity"])
        ax.scatter(g, d, s=6, alpha=0.35, label=f"seed {seed} (rho {record['scnn']['rho_probe']:.2f})")
        edges = np.arange(0.0, NEAR + 0.5, 0.5)
        idx = np.digitize(g, edges) - 1
        centres = [(edges[i] + edges[i + 1]) / 2 for i in range(len(edges) - 1) if (idx == i).any()]
        means = [float(d[idx == i].mean()) for i in range(len(edges) - 1) if (idx == i).any()]
        ax.plot(centres, means, marker="o")
    ax.set_xlabel("geodesic distance view → goal (m)")
    ax.set_ylabel("SCNN dissimilarity d̂")
    ax.set_title("Dissimilarity against distance on unseen scenes (seed Fig. 12)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def few_shot_plot(curve: dict[str, Any], path: Path) -> Path:
    """rho (left axis) and accuracy at the configured threshold (right axis) against the training-set size."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = [int(n) for n in curve]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    rho = [curve[str(n)]["rho_probe"] for n in sizes]
    ax.errorbar(sizes, [r["mean"] for r in rho], yerr=[0 if math.isnan(r["ci95"]) else r["ci95"] for r in rho],
                marker="o", capsize=3, label="Spearman rho (probe pairs)")
    acc = [curve[str(n)]["accuracy_at_config"] for n in sizes]
    ax.errorbar(sizes, [a["mean"] for a in acc], yerr=[0 if math.isnan(a["ci95"]) else a["ci95"] for a in acc],
                marker="s", capsize=3, label="accuracy at the reward threshold")
    ax.axvline(89, color="grey", ls=":", label="the seed's 89 images")
    ax.set_xscale("log")
    ax.set_xlabel("training images")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title("Few-shot curve on unseen scenes")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _ci(stats: dict[str, float]) -> str:
    if stats.get("n", 0) > 1:
        return f"{stats['mean']:.3f} ± {stats['ci95']:.3f}"
    return f"{stats.get('mean', math.nan):.3f}"


def table(results: dict[str, Any]) -> str:
    lines = ["# siamese-reward evidence", "", f"seeds {results['seeds']}, {results['test_scenes']} unseen test "
             f"scenes, {results['test_episodes']} test episodes per seed", "",
             "## SCNN on unseen scenes (mean ± 95% CI over seeds)", "",
             f"- Spearman rho, d̂ vs geodesic, probe pairs within {NEAR:g} m (Fig. 12 set-up): "
             f"{_ci(results['scnn']['rho_probe'])}",
             f"- Spearman rho, same-scene pairs of any heading within {NEAR:g} m: "
             f"{_ci(results['scnn']['rho_any_heading'])}", "", "| threshold | accuracy |", "| --- | --- |"]
    lines += [f"| {t} | {_ci(v)} |" for t, v in results["scnn"]["sweep"].items()]
    lines += ["", "## Few-shot curve", "", "| images | rho (probe) | accuracy at threshold | best accuracy |",
              "| --- | --- | --- | --- |"]
    lines += [f"| {n} | {_ci(v['rho_probe'])} | {_ci(v['accuracy_at_config'])} | {_ci(v['best_accuracy'])} |"
              for n, v in results["few_shot"].items()]
    lines += ["", f"rho stops improving (within {PLATEAU}) at {results['rho_plateau_images']} images", ""]
    nav = results.get("navigation")
    if nav:
        lines += ["## Navigation, 1-3 m image-goal test episodes (all seeds pooled; 95% CI)", "",
                  "| policy | n | success | SPL |", "| --- | --- | --- | --- |"]
        for name, row in nav["policies"].items():
            lines.append(f"| {name} | {row['success']['n']} | {row['success']['mean']:.3f} "
                         f"[{row['success']['low']:.3f}, {row['success']['high']:.3f}] | {_ci(row['spl'])} |")
        ratio = nav.get("success_ratio_learned_to_oracle")
        lines += ["", f"learned / oracle success: {ratio:.2f}" if ratio is not None else "learned / oracle: -",
                  f"learned above random (CIs apart): {nav.get('learned_above_random_cis_apart')}; oracle above "
                  f"random: {nav.get('oracle_above_random_cis_apart')}"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
