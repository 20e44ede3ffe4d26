"""The ranking study (issue 25): every architecture of a sample trained alone, and scored through supernets.

`autonav rank` (:mod:`autonav.commands.rank`) is its command. A study folder holds:

* ``study.json``: the config and evaluation settings the folder was made with (a later run with other ones
  is refused in one line) and the architectures in it (a later run may add some: a new search's α*);
* ``data/seed<k>``: the frames and demonstrations every architecture of training seed k shares, as
  ``benchmarks/evidence/compare.py`` shares them; ``heldout``: demonstrations on ``val`` scenes for the BC NLL;
* ``archs/<arch>/seed<k>``: one **trial** per (architecture, seed), the retrain's ``aux`` and ``bc``
  stages at the config's budget, then the held-out BC NLL (``nll.json``) and Success / SPL on the same
  ``test`` episodes for every architecture (``eval.json``), gathered in ``result.json``. Each step resumes
  from what the folder holds, so a killed trial (a Ray worker's death included) continues where it stopped;
* ``supernet/<name>.json``: the D_V BC loss of every architecture through one finished search's frozen
  supernet and policy (what ``autonav search`` ranks by), cached by the search's digest.

The standalone score is the retrain's own protocol without DAgger and PPO, since the seed's Table 2 ranks
by BC. BC's periodic validation only logs (it keeps no checkpoint by it), so the study validates once, at the
end, on a smaller set; the trained weights are those of the config's budget either way.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.config import to_dict
from autonav.errors import ConfigError
from autonav.experiment import ExperimentConfig
from autonav.policy.agent import IN_CHANNELS
from autonav.policy.demos import DemoSet, collect_demonstrations, load_demonstrations
from autonav.search_space import Architecture
from autonav.search_space.spaces import get_space
from autonav.utils.checkpoint import atomic_write_json
from autonav.utils.files import file_digest
from autonav.utils.trials import Trial

STUDY_FILE = "study.json"
NLL_CHUNK_LEN, NLL_LANES = 64, 16


def arch_slug(arch: Architecture) -> str:
    """A folder name for an architecture: ``S:c7-c3-c3-c3`` -> ``S-c7-c3-c3-c3``."""
    return arch.to_string().replace(":", "-")


def trial_config(config: ExperimentConfig) -> ExperimentConfig:
    """The part of ``config`` a standalone trial trains and evaluates under: the run seed (each trial sets its
    own), the ``search:`` section and the retrain's DAgger and PPO (no trial runs them) put at their defaults,
    so resizing those in the config file keeps a study folder usable."""
    from autonav.retrain.config import RetrainConfig

    default = ExperimentConfig()
    retrain = dataclasses.replace(config.retrain, dagger=RetrainConfig().dagger, ppo=RetrainConfig().ppo)
    return dataclasses.replace(config, seed=0, search=default.search, retrain=retrain)


@dataclass(frozen=True)
class StudySettings:
    """What makes two study runs comparable: the same trial config, test episodes and held-out demonstrations."""

    space: str
    episodes: int
    episode_seed: int
    episodes_per_scene: int
    heldout: int
    heldout_scenes: int

    def check_against(self, folder: Path, config: ExperimentConfig) -> None:
        """Refuse ``folder`` if it was made with other settings (one line naming the first difference). The
        config is compared key by key as a run folder's is (:func:`autonav.experiment.config_difference`), so a
        field added to autonav since compares at its default."""
        from autonav.experiment import config_difference

        path = folder / STUDY_FILE
        if not path.is_file():
            return
        try:
            manifest = json.loads(path.read_text())
            stored, tree = manifest["settings"], manifest["trial_config"]
        except (OSError, ValueError, KeyError, TypeError):
            raise ConfigError(f"{path}: not a ranking-study manifest; use another --out") from None
        diff = config_difference(tree, trial_config(config))
        if diff is not None:
            key, before, now = diff
            raise ConfigError(f"{folder}: this study folder was made with another config ({key} was {before!r}, "
                              f"now {now!r}); use another --out or the same settings")
        for key, value in dataclasses.asdict(self).items():
            if stored.get(key) != value:
                raise ConfigError(f"{folder}: this study folder was made with {key} = {stored.get(key)!r} (now "
                                  f"{value!r}); use another --out or the same settings")


def write_manifest(folder: Path, settings: StudySettings, config: ExperimentConfig, archs: Sequence[Architecture],
                   config_path: str) -> None:
    """``study.json``: the settings and the architectures (kept in order; new ones appended)."""
    path = folder / STUDY_FILE
    known: list[str] = json.loads(path.read_text())["archs"] if path.is_file() else []
    for arch in archs:
        if arch.to_string() not in known:
            known.append(arch.to_string())
    tree = json.loads(path.read_text())["trial_config"] if path.is_file() else to_dict(trial_config(config))
    atomic_write_json(path, {"settings": dataclasses.asdict(settings), "config": config_path, "trial_config": tree,
                             "archs": known})


@dataclass(frozen=True)
class TrialJob:
    """One trial's work: collect a seed's data (``arch`` None) or train and score ``arch`` at ``seed``."""

    arch: Architecture | None
    seed: int
    config: ExperimentConfig
    study: Path
    episodes: list
    settings: StudySettings
    progress: bool = False


def data_dir(study: Path, seed: int) -> Path:
    return study / "data" / f"seed{seed}"


def heldout_dir(study: Path) -> Path:
    return study / "heldout"


def collect_heldout(study: Path, config: ExperimentConfig, settings: StudySettings, progress: bool) -> Path:
    """Demonstrations on ``val`` scenes that no architecture trains on: the standalone BC NLL's data."""
    d = config.demos
    return collect_demonstrations(heldout_dir(study), num_episodes=settings.heldout,
                                  num_scenes=settings.heldout_scenes, sim=config.sim, seed=settings.episode_seed,
                                  bands=d.bands, action_noise=0.0, max_steps=d.max_steps, workers=d.workers,
                                  progress=progress, split="val")


def heldout_nll(agent: Any, demos: DemoSet) -> tuple[float, float]:
    """Mean BC negative log-likelihood (and accuracy) of the expert's labels under ``agent`` over every step of
    ``demos``, its GRU state carried through each episode as when acting."""
    from autonav.policy.nll import demonstration_nll
    from autonav.retrain.bc import encode_demonstrations

    return demonstration_nll(agent.policy, encode_demonstrations(agent.view, demos), NLL_CHUNK_LEN, NLL_LANES)


def _cached(path: Path, key: dict[str, Any], compute: Any) -> Any:
    """``compute()``'s value, stored in ``path`` with ``key``; read back when the key matches."""
    if path.is_file():
        try:
            stored = json.loads(path.read_text())
            if stored.get("key") == key:
                return stored["value"]
        except ValueError:
            pass  # a torn file (atomic writes make this rare): compute again
    value = compute()
    atomic_write_json(path, {"key": key, "value": value})
    return value


def run_trial(trial: Trial) -> None:
    """One study trial (module docstring), in this process or a Ray worker; resumes from ``trial.out``."""
    from autonav.retrain.agent import load_agent
    from autonav.retrain.evaluate import evaluate_agent, task_config
    from autonav.retrain.stages import Retrain, run_retrain
    from autonav.utils.json_data import json_safe

    torch.set_num_threads(1)
    job: TrialJob = trial.args
    cfg = dataclasses.replace(job.config, seed=job.seed)
    if job.arch is None:  # the data trial of one seed (and the shared held-out set, once)
        from autonav.search_space import baseline_architecture

        size = (cfg.sim.height, cfg.sim.width)
        Retrain(baseline_architecture(IN_CHANNELS, size), cfg, trial.out / "unused", data_dir=data_dir(job.study, job.seed),
                progress=job.progress).collect_data()
        collect_heldout(job.study, cfg, job.settings, job.progress)
        return
    out = trial.out
    run_retrain(job.arch, cfg, out, stages=["aux", "bc"], data_dir=data_dir(job.study, job.seed), resume=True,
                progress=job.progress)
    agent = load_agent(out / "bc" / "agent.pt")
    held = heldout_dir(job.study)
    nll_key = {"heldout": str(held.relative_to(job.study)), "demos": job.settings.heldout, "digest": file_digest(
        out / "bc" / "agent.pt")}
    nll, acc = _cached(out / "nll.json", nll_key, lambda: list(heldout_nll(agent, load_demonstrations(held))))
    task = task_config(cfg.sim, cfg.retrain)
    eval_key = {"episodes": job.settings.episodes, "episode_seed": job.settings.episode_seed,
                "episodes_per_scene": job.settings.episodes_per_scene, "temperature": cfg.retrain.temperature,
                "digest": nll_key["digest"]}
    records = _cached(out / "eval.json", eval_key, lambda: json_safe([r.as_dict() for r in evaluate_agent(
        agent, job.episodes, task, temperature=cfg.retrain.temperature, workers=0, envs=8, split="test").records]))
    atomic_write_json(out / "result.json", json_safe({
        "arch": job.arch.to_string(), "indices": list(job.arch.indices), "seed": job.seed,
        "heldout_nll": nll, "heldout_accuracy": acc,
        "spl_mean": float(np.mean([r["spl"] for r in records])),
        "success_mean": float(np.mean([r["success"] for r in records])),
        "episode_ids": [r["episode_id"] for r in records],
        "spl": [r["spl"] for r in records], "success": [r["success"] for r in records]}))


def read_result(study: Path, arch: Architecture, seed: int) -> dict[str, Any] | None:
    """A finished trial's ``result.json``, or None while it has not finished."""
    path = study / "archs" / arch_slug(arch) / f"seed{seed}" / "result.json"
    return json.loads(path.read_text()) if path.is_file() else None


# -- the supernet side -----------------------------------------------------------------------------------
def supernet_scores(run: Path, archs: Sequence[Architecture], cache_dir: Path) -> dict[str, float]:
    """D_V BC loss of each architecture through the finished search ``run``'s frozen supernet and policy (the
    loss its β update descends), cached in ``cache_dir`` by the search's weights."""
    from autonav.search.trained import load_trained_search

    cache = cache_dir / f"{run.name}.json"
    stored: dict[str, float] = {}
    digest = _search_digest(run)
    if cache.is_file():
        data = json.loads(cache.read_text())
        if data.get("digest") == digest:
            stored = data["losses"]
    missing = [a for a in archs if a.to_string() not in stored]
    if missing:
        search = load_trained_search(run)
        space = get_space(search.config.encoder.space).name
        wrong = [a.to_string() for a in archs if a.space != space]
        if wrong:
            raise ConfigError(f"{run}: a search of space {space} cannot score {wrong[0]}")
        for arch in missing:
            stored[arch.to_string()] = search.loss(arch.indices)
            atomic_write_json(cache, {"run": str(run), "digest": digest, "losses": stored})
    return {a.to_string(): float(stored[a.to_string()]) for a in archs}


def _search_digest(run: Path) -> str:
    parts = [run / "stage1" / "encoder.pt", run / "stage2" / "checkpoint.pt", run / "config.yaml"]
    missing = [p for p in parts if not p.is_file()]
    if missing:
        raise ConfigError(f"{missing[0]}: missing; --search needs a finished `autonav search` folder")
    return "-".join(file_digest(p) for p in parts)


# -- the study as a whole: which architectures, the trials, the report ----------------------------------------
@dataclass(frozen=True)
class RankOptions:
    """What `autonav rank` was asked for (its command line, :mod:`autonav.commands.rank`)."""

    config: Path
    out: Path
    archs: int = 24
    arch_seed: int = 0
    searches: tuple[Path, ...] = ()
    seeds: int = 1
    episodes: int = 200
    episodes_per_scene: int = 4
    episode_seed: int = 0
    heldout: int = 200
    overrides: tuple[str, ...] = ()
    noise_archs: int = 0
    """Train the first this many architectures (the named ones first) once more, at seed ``seeds``: how far
    two training seeds of one architecture disagree, against how far architectures differ, bounds the τ
    any supernet can reach."""
    report_only: bool = False
    progress: bool = False
    ray: str | None = None
    max_retries: int = 2
    trial_cpus: float = 1.0


def study_config(options: RankOptions) -> ExperimentConfig:
    """The config's budget, with BC validated once, at the end, on 30 episodes (validation keeps nothing)."""
    from autonav.experiment import load_experiment_config

    probe = load_experiment_config(options.config, options.overrides)
    overrides = [f"retrain.validation.every={probe.retrain.bc.iterations}", "retrain.validation.episodes=30",
                 *options.overrides]
    return load_experiment_config(options.config, overrides)


def architectures(options: RankOptions, config: ExperimentConfig) -> tuple[list[Architecture], dict[str, str]]:
    """The study's architectures and a label for each named one (SplitNet, the searches' α*)."""
    from autonav.search.ranking import extreme_architectures, study_architectures
    from autonav.search_space import baseline_architecture, load_architecture

    space = config.encoder.space
    size = (config.sim.height, config.sim.width)
    labels: dict[str, str] = {}
    named: list[tuple[int, ...]] = []
    if space == "S":
        splitnet = baseline_architecture(IN_CHANNELS, size)
        named.append(splitnet.indices)
        labels[splitnet.to_string()] = "SplitNet"
    named += extreme_architectures(space)
    searched: list[tuple[int, ...]] = []
    for run in options.searches:
        path = run / "architecture.json"
        if not path.is_file():
            raise ConfigError(f"{path}: missing; --search needs a finished `autonav search` folder")
        arch = load_architecture(path)
        if arch.space != space:
            raise ConfigError(f"{path}: an architecture of space {arch.space}, but the study ranks space {space} "
                              f"({options.config}: encoder.space)")
        searched.append(arch.indices)
        labels[arch.to_string()] = (labels.get(arch.to_string(), "") + f" α*({run.name})").strip()
    # the uniform sample depends on the fixed points alone, so adding a search later never changes it;
    # an α* that the sample already holds is not trained twice
    indices = study_architectures(space, options.archs, options.arch_seed, named)
    indices += [a for a in dict.fromkeys(searched) if a not in indices]
    return [Architecture.from_indices(space, i, IN_CHANNELS, size) for i in indices], labels


def run_study(options: RankOptions) -> dict[str, Any]:
    """Train and score what is missing (unless ``report_only``), then the report; writes ``results.json``,
    ``table.md`` and ``scatter.png`` into the study folder and returns the report."""
    import time

    from autonav.retrain.evaluate import make_episodes
    from autonav.utils.files import atomic_write_bytes
    from autonav.utils.json_data import json_safe
    from autonav.utils.trials import check_ray, ray_session, run_trials

    started = time.perf_counter()
    check_ray(options.ray)
    config = study_config(options)
    archs, labels = architectures(options, config)
    settings = StudySettings(config.encoder.space, options.episodes, options.episode_seed,
                             options.episodes_per_scene, options.heldout, max(1, options.heldout // 10))
    settings.check_against(options.out, config)
    options.out.mkdir(parents=True, exist_ok=True)
    write_manifest(options.out, settings, config, archs, str(options.config))
    seeds = list(range(options.seeds))
    if not options.report_only:
        episodes = make_episodes("test", options.episodes, options.episode_seed, config.sim,
                                 episodes_per_scene=options.episodes_per_scene)

        def job(arch: Architecture | None, seed: int) -> TrialJob:
            return TrialJob(arch, seed, config, options.out, episodes, settings, options.progress)

        extra = options.seeds  # the noise trials' seed
        noisy = archs[:options.noise_archs]
        data = [Trial(f"data/seed{s}", options.out / "data" / f"seed{s}", job(None, s))
                for s in (seeds + [extra] if noisy else seeds)]
        wanted = [(a, s) for s in seeds for a in archs] + [(a, extra) for a in noisy]
        trials = [Trial(f"{a.to_string()}/seed{s}", options.out / "archs" / arch_slug(a) / f"seed{s}", job(a, s))
                  for a, s in wanted if read_result(options.out, a, s) is None]
        where = "sequentially" if options.ray is None else f"on Ray ({options.ray})"
        print(f"{len(archs)} architectures x {len(seeds)} seed(s): {len(trials)} trial(s) to run {where}", flush=True)
        with ray_session(options.ray):
            run_trials(data, run_trial, options.ray, options.max_retries, cpus_per_trial=options.trial_cpus)
            run_trials(trials, logged_trial, options.ray, options.max_retries, cpus_per_trial=options.trial_cpus)
    report = build_report(options, archs, labels, seeds)
    report["seed_noise"] = seed_noise(options, archs, report["rows"])
    report["wall_s"] = time.perf_counter() - started
    atomic_write_json(options.out / "results.json", json_safe(report))
    atomic_write_bytes(options.out / "table.md", markdown(report).encode())
    if report["rows"] and report["supernets"]:
        plot_scatter(report, options.out / "scatter.png")
    return report


def logged_trial(trial: Trial) -> None:
    """:func:`run_trial` with one progress line when it finishes (its figures and wall time)."""
    import time

    begun = time.perf_counter()
    run_trial(trial)
    result = json.loads((trial.out / "result.json").read_text())
    print(f"  {trial.name}: NLL {result['heldout_nll']:.4f}, SPL {result['spl_mean']:.3f}, success "
          f"{result['success_mean']:.3f} ({time.perf_counter() - begun:.0f} s)", flush=True)


def build_report(options: RankOptions, archs: list[Architecture], labels: dict[str, str],
                 seeds: list[int]) -> dict[str, Any]:
    """The study's figures from the finished trials (architectures whose every seed has finished)."""
    from autonav.search.ranking import agreement, paired_difference, rank_of
    from autonav.search_space import load_architecture

    rows = []
    for arch in archs:
        results = [read_result(options.out, arch, s) for s in seeds]
        if any(r is None for r in results):
            continue
        ids = results[0]["episode_ids"]
        if any(r["episode_ids"] != ids for r in results):
            raise ConfigError(f"{arch.to_string()}: its trials were scored on different episodes")
        rows.append({"arch": arch.to_string(), "label": labels.get(arch.to_string(), ""),
                     "nll": float(np.mean([r["heldout_nll"] for r in results])),
                     "spl": float(np.mean([r["spl_mean"] for r in results])),
                     "success": float(np.mean([r["success_mean"] for r in results])),
                     "episode_spl": np.mean([r["spl"] for r in results], axis=0).tolist(), "episode_ids": ids})
    if rows and any(r["episode_ids"] != rows[0]["episode_ids"] for r in rows):
        raise ConfigError(f"{options.out}: architectures were scored on different episodes")
    report: dict[str, Any] = {"config": str(options.config), "seeds": seeds, "finished": len(rows), "of": len(archs),
                              "rows": rows, "supernets": [], "episodes": options.episodes}
    if len(rows) < 3:
        return report
    nll = [-r["nll"] for r in rows]
    spl = [r["spl"] for r in rows]
    report["standalone_nll_vs_spl"] = agreement(nll, spl).to_dict()
    standalone_rank = {r["arch"]: rank_of(spl, i) for i, r in enumerate(rows)}
    nll_rank = {r["arch"]: rank_of(nll, i) for i, r in enumerate(rows)}
    report["standalone_rank_by_spl"] = standalone_rank
    best = int(np.argmax(spl))
    splitnet = next((i for i, r in enumerate(rows) if r["label"] == "SplitNet"), None)
    if splitnet is not None:
        report["best_minus_splitnet"] = {"best": rows[best]["arch"], **paired_difference(
            rows[best]["episode_spl"], rows[splitnet]["episode_spl"])}
        report["median_minus_splitnet_spl"] = float(np.median(spl) - spl[splitnet])
    by_string = {a.to_string(): a for a in archs}
    for run in options.searches:
        losses = supernet_scores(run, [by_string[r["arch"]] for r in rows], options.out / "supernet")
        score = [-losses[r["arch"]] for r in rows]
        alpha = load_architecture(run / "architecture.json").to_string()
        pick = rows[int(np.argmax(score))]["arch"]
        report["supernets"].append({
            "run": str(run), "alpha": alpha, "losses": [losses[r["arch"]] for r in rows],
            "vs_nll": agreement(score, nll).to_dict(), "vs_spl": agreement(score, spl).to_dict(),
            "alpha_standalone_rank": standalone_rank.get(alpha), "alpha_nll_rank": nll_rank.get(alpha),
            "pick": pick, "pick_standalone_rank": standalone_rank[pick]})
    return report


def seed_noise(options: RankOptions, archs: list[Architecture], rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """How much a second training seed moves an architecture's standalone scores, against the spread of the
    sample (``noise_archs``): the mean |Δ| over the re-trained architectures and the sample's SD."""
    pairs = []
    for arch in archs[:options.noise_archs]:
        again = read_result(options.out, arch, options.seeds)
        row = next((r for r in rows if r["arch"] == arch.to_string()), None)
        if again is not None and row is not None:
            pairs.append({"arch": row["arch"], "nll": [row["nll"], again["heldout_nll"]],
                          "spl": [row["spl"], again["spl_mean"]]})
    if not pairs or len(rows) < 2:
        return None
    out: dict[str, Any] = {"archs": pairs}
    for metric in ("nll", "spl"):
        out[f"{metric}_seed_abs_diff"] = float(np.mean([abs(p[metric][0] - p[metric][1]) for p in pairs]))
        out[f"{metric}_sample_sd"] = float(np.std([r[metric] for r in rows], ddof=1))
    return out


def _ci(stats: dict[str, Any], key: str) -> str:
    low, high = stats[f"{key}_ci95"]
    return f"{stats[key]:+.3f} [{low:+.3f}, {high:+.3f}]"


def markdown(report: dict[str, Any]) -> str:
    """``table.md``: the agreement figures, then one row per architecture, best standalone SPL first."""
    rows = report["rows"]
    lines = [f"# Ranking study ({report['config']}; {report['finished']} of {report['of']} architectures finished, "
             f"seeds {report['seeds']}, {report['episodes']} test episodes)", ""]
    if "standalone_nll_vs_spl" in report:
        s = report["standalone_nll_vs_spl"]
        lines.append(f"Standalone NLL against standalone SPL: τ {_ci(s, 'kendall_tau')}, ρ {_ci(s, 'spearman_rho')}.")
    if "best_minus_splitnet" in report:
        b = report["best_minus_splitnet"]
        lines.append(f"Best of the sample by standalone SPL ({b['best']}) − SplitNet, paired over {b['n']} episodes: "
                     f"{b['mean']:+.3f} ± {b['ci95']:.3f} SPL (the best of many noisy means, so optimistic). "
                     f"Median of the sample − SplitNet: {report['median_minus_splitnet_spl']:+.3f}.")
    for sn in report["supernets"]:
        lines += ["", f"Supernet `{sn['run']}` (α* {sn['alpha']}: standalone rank {sn['alpha_standalone_rank']} by "
                      f"SPL, {sn['alpha_nll_rank']} by NLL, of {len(rows)}; its best-scored architecture "
                      f"{sn['pick']}: standalone rank {sn['pick_standalone_rank']}):",
                  f"- against standalone NLL: τ {_ci(sn['vs_nll'], 'kendall_tau')}, "
                  f"ρ {_ci(sn['vs_nll'], 'spearman_rho')}, top-5 overlap {sn['vs_nll']['top5_overlap']}",
                  f"- against standalone SPL: τ {_ci(sn['vs_spl'], 'kendall_tau')}, "
                  f"ρ {_ci(sn['vs_spl'], 'spearman_rho')}, top-5 overlap {sn['vs_spl']['top5_overlap']}"]
    noise = report.get("seed_noise")
    if noise:
        lines += ["", f"Seed noise ({len(noise['archs'])} architectures trained at a second seed): held-out NLL moves "
                      f"{noise['nll_seed_abs_diff']:.4f} on average against a sample SD of {noise['nll_sample_sd']:.4f}; "
                      f"SPL {noise['spl_seed_abs_diff']:.3f} against {noise['spl_sample_sd']:.3f}."]
    header = "| architecture | label | held-out NLL | SPL | Success |" + "".join(
        f" supernet {i + 1} D_V loss |" for i in range(len(report["supernets"])))
    lines += ["", header, "| --- | --- | --: | --: | --: |" + " --: |" * len(report["supernets"])]
    for i in np.argsort([-r["spl"] for r in rows], kind="stable"):
        r = rows[i]
        extra = "".join(f" {sn['losses'][i]:.4f} |" for sn in report["supernets"])
        lines.append(f"| {r['arch']} | {r['label']} | {r['nll']:.4f} | {r['spl']:.3f} | {r['success']:.3f} |{extra}")
    lines += ["", "τ and ρ: higher-is-better scores (negated losses), so τ > 0 is agreement; 95% CIs by a "
                  "percentile bootstrap over architectures."]
    return "\n".join(lines) + "\n"


def plot_scatter(report: dict[str, Any], path: Path) -> None:
    """Supernet D_V loss against standalone SPL, one panel per supernet; the named architectures in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, sns = report["rows"], report["supernets"]
    fig, axes = plt.subplots(1, len(sns), figsize=(5 * len(sns), 4.2), dpi=110, squeeze=False)
    for ax, sn in zip(axes[0], sns):
        ax.scatter(sn["losses"], [r["spl"] for r in rows], s=18, color="#5b8fc9")
        for i, r in enumerate(rows):
            if r["label"]:
                ax.scatter([sn["losses"][i]], [r["spl"]], s=30, color="#c0392b")
                ax.annotate(r["label"], (sn["losses"][i], r["spl"]), fontsize=7)
        ax.set_xlabel(f"supernet D_V BC loss ({Path(sn['run']).name}; lower is better)")
        ax.set_ylabel("standalone SPL on test scenes")
        ax.set_title(f"τ vs SPL {sn['vs_spl']['kendall_tau']:+.2f}, vs NLL {sn['vs_nll']['kendall_tau']:+.2f}",
                     fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
