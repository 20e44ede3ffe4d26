"""Our recurrent PPO against sb3-contrib's ``RecurrentPPO``, side by side in one run.

    python benchmarks/evidence/ppo_vs_sb3.py [--config searches/quick.yaml] [--checkpoint runs/x/agent.pt | --arch a.json]
        [--steps 16384] [--num-envs 2] [--num-steps 128] [--epochs 4] [--minibatches 1] [--val-episodes 20]
        [--out runs/ppo_vs_sb3]

Both learners train a fresh recurrent policy for the same number of environment steps on the same
``SubprocVecEnv`` of ``PointNavEnv`` (train scenes, self-sampled episodes, AN-Eq. 1's reward) through the same
frozen encoder: the one of ``--checkpoint`` (an `autonav retrain` agent), else ``--arch`` (or SplitNet's
baseline) with seeded random weights. SB3 sees it through :class:`autonav.rl.SearchedEncoderExtractor`.
The PPO settings are the config's ``retrain.ppo`` section (flags override): the same rollout length,
epochs, minibatches, gamma, GAE lambda, clip range (policy and value), entropy / value coefficients,
gradient clip, Adam learning rate, epsilon and weight decay.

The policies are as close as the two libraries allow: ours is projection -> GRU (goal and previous action
in its input) -> linear actor and critic; SB3's is the extractor's projection to ``hidden_size`` (goal
appended) -> one LSTM shared by actor and critic (``shared_lstm``) -> linear heads (``net_arch=[]``).

Printed and written to ``OUT/results.json``: env-steps/s of each training run (wall clock from the first
rollout to the last update; env start-up excluded) and validation Success / SPL of each trained policy on
the same ``val`` episodes (argmax actions), with the machine's load average.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from autonav.config import to_dict
from autonav.evaluation import EvalState, evaluate
from autonav.metrics import format_summary
from autonav.policy import IN_CHANNELS
from autonav.retrain.agent import AgentPolicy, frozen_view, load_agent, new_policy
from autonav.retrain.evaluate import (
    agent_task,
    make_episodes,
    task_config,
)
from autonav.experiment import ExperimentConfig, load_experiment_config
from autonav.search_space import baseline_architecture, build_encoder, load_architecture
from autonav.utils.bench import run_main, write_report


class SB3Policy:
    """A trained ``RecurrentPPO`` as an :func:`autonav.evaluation.evaluate` policy (LSTM state in memory)."""

    def __init__(self, model: Any, deterministic: bool = True) -> None:
        self.model = model
        self.deterministic = deterministic

    def __call__(self, obs: dict[str, Any], state: EvalState) -> int:
        batch = {k: np.asarray(v)[None] for k, v in obs.items()}
        start = np.array([state.step == 0])
        action, lstm = self.model.predict(batch, state=state.memory.get("lstm"), episode_start=start,
                                          deterministic=self.deterministic)
        state.memory["lstm"] = lstm
        return int(np.asarray(action).reshape(-1)[0])


def _encoder(args: argparse.Namespace, config: ExperimentConfig) -> tuple[torch.nn.Module, str, bool]:
    """The frozen encoder both learners look through, a description, and whether it is blind."""
    if args.checkpoint is not None:
        agent = load_agent(args.checkpoint)
        return agent.encoder, f"{agent.arch.to_string()} from {args.checkpoint}", agent.blind
    size = (config.sim.height, config.sim.width)
    arch = load_architecture(args.arch) if args.arch is not None else baseline_architecture(IN_CHANNELS, size)
    with torch.random.fork_rng():
        torch.manual_seed(args.seed)
        encoder = build_encoder(arch, config.encoder.feature_dim)
    return encoder, f"{arch.to_string()} (random init, seed {args.seed})", False


def _vec_env(config: ExperimentConfig, num_envs: int) -> Any:
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from autonav.envs import PointNavEnv

    ppo = config.retrain.ppo
    task = dataclasses.replace(task_config(config.sim, config.retrain), num_scenes=ppo.scenes,
                               episodes_per_scene=ppo.episodes_per_scene)
    return SubprocVecEnv([partial(PointNavEnv, task, "train") for _ in range(num_envs)], start_method="spawn")


def train_ours(encoder: torch.nn.Module, blind: bool, config: ExperimentConfig, args: argparse.Namespace
               ) -> tuple[AgentPolicy, dict[str, Any]]:
    from autonav.policy import Agent
    from autonav.rl import train_ppo

    ppo = config.retrain.ppo
    policy = new_policy(config.encoder.feature_dim, config.retrain.hidden_size, args.seed)
    agent = Agent(frozen_view(encoder, blind), policy, freeze_encoder=True)
    out = args.out / "ours"
    shutil.rmtree(out, ignore_errors=True)  # this benchmark's own scratch folder
    env = _vec_env(config, ppo.num_envs)
    try:
        env.reset()
        start = time.perf_counter()
        summary = train_ppo(agent, env, ppo.ppo_config(args.seed), args.steps, out, progress=not args.no_progress)
        seconds = time.perf_counter() - start
    finally:
        env.close()
    steps = int(summary["global_step"])
    return (AgentPolicy(encoder, policy, blind=blind),
            {"steps": steps, "seconds": seconds, "steps_per_s": steps / seconds,
             "train_window": {k: summary[k] for k in ("episode_return", "success", "spl")}})


def train_sb3(encoder: torch.nn.Module, blind: bool, config: ExperimentConfig, args: argparse.Namespace
              ) -> tuple[SB3Policy, dict[str, Any]]:
    from sb3_contrib import RecurrentPPO

    from autonav.rl import SearchedEncoderExtractor

    ppo = config.retrain.ppo
    hidden = config.retrain.hidden_size
    env = _vec_env(config, ppo.num_envs)
    try:
        model = RecurrentPPO(
            "MultiInputLstmPolicy", env, learning_rate=ppo.lr, n_steps=ppo.num_steps,
            batch_size=ppo.num_envs * ppo.num_steps // ppo.num_minibatches, n_epochs=ppo.num_epochs,
            gamma=ppo.gamma, gae_lambda=ppo.gae_lambda, clip_range=ppo.clip_coef,
            clip_range_vf=ppo.clip_coef if ppo.clip_value_loss else None, normalize_advantage=ppo.norm_adv,
            ent_coef=ppo.entropy_coef, vf_coef=ppo.value_coef, max_grad_norm=ppo.max_grad_norm,
            target_kl=ppo.target_kl, seed=args.seed, device="cpu",
            policy_kwargs={
                "features_extractor_class": SearchedEncoderExtractor,
                "features_extractor_kwargs": {"encoder": frozen_view(encoder, blind), "features_dim": hidden},
                "net_arch": [], "lstm_hidden_size": hidden, "n_lstm_layers": 1, "shared_lstm": True,
                "enable_critic_lstm": False,
                "optimizer_kwargs": {"eps": ppo.adam_eps, "weight_decay": ppo.weight_decay},
            },
        )
        start = time.perf_counter()
        model.learn(total_timesteps=args.steps, progress_bar=False)
        seconds = time.perf_counter() - start
    finally:
        env.close()
    steps = int(model.num_timesteps)
    window = list(model.ep_info_buffer)
    ret = float(np.mean([e["r"] for e in window])) if window else float("nan")
    return SB3Policy(model), {"steps": steps, "seconds": seconds, "steps_per_s": steps / seconds,
                              "train_window": {"episode_return": ret}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path("searches/quick.yaml"))
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--checkpoint", type=Path, default=None, help="agent.pt whose frozen encoder both use")
    source.add_argument("--arch", type=Path, default=None, help="architecture JSON (random init); default baseline")
    parser.add_argument("--steps", type=int, default=None, help="env steps per learner (default retrain.ppo.total_steps)")
    parser.add_argument("--num-envs", type=int, default=None)
    parser.add_argument("--num-steps", type=int, default=None, help="rollout length per env")
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--minibatches", type=int, default=None)
    parser.add_argument("--val-episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("runs/ppo_vs_sb3"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    return run_main("ppo_vs_sb3", _run, args)


def _run(args: argparse.Namespace) -> int:
    config = load_experiment_config(args.config)
    if args.checkpoint is not None:  # the agent's own camera, step limit and reward; PPO from --config
        spec = agent_task(load_agent(args.checkpoint), str(args.checkpoint))
        config = dataclasses.replace(config, sim=spec.sim, retrain=dataclasses.replace(
            config.retrain, max_steps=spec.max_steps, reward=spec.reward))
    overrides = {k: v for k, v in (("num_envs", args.num_envs), ("num_steps", args.num_steps),
                                    ("num_epochs", args.epochs), ("num_minibatches", args.minibatches))
                 if v is not None}
    ppo = dataclasses.replace(config.retrain.ppo, **overrides)
    config = dataclasses.replace(config, retrain=dataclasses.replace(config.retrain, ppo=ppo))
    args.steps = args.steps or ppo.total_steps
    args.out.mkdir(parents=True, exist_ok=True)
    encoder, described, blind = _encoder(args, config)
    encoder.requires_grad_(False)
    encoder.eval()
    before = {k: v.clone() for k, v in encoder.state_dict().items()}

    results: dict[str, Any] = {}
    episodes = make_episodes("val", args.val_episodes, 0, config.sim)
    for name, train in (("autonav", train_ours), ("sb3-contrib", train_sb3)):
        print(f"training {name} RecurrentPPO for {args.steps} steps ...", flush=True)
        policy, stats = train(encoder, blind, config, args)
        val = evaluate(policy, episodes, "pointnav", task_config(config.sim, config.retrain), split="val")
        metrics = ("success", "spl", "soft_spl", "distance_to_goal")
        stats["validation"] = {m: val.summary[m] for m in metrics}
        stats["validation_line"] = format_summary(val.summary, metrics)
        results[name] = stats
    unchanged = all(torch.equal(before[k], v) for k, v in encoder.state_dict().items())

    load = [round(v, 2) for v in os.getloadavg()]
    print(f"\nencoder {described}, frozen (bitwise unchanged: {unchanged}); {ppo.num_envs} envs x "
          f"{ppo.num_steps} steps, {ppo.num_epochs} epochs, {ppo.num_minibatches} minibatch(es); "
          f"{config.sim.width}x{config.sim.height}; load average {load}")
    print(f"{'learner':<14}{'steps':>8}{'seconds':>9}{'steps/s':>9}   validation ({args.val_episodes} val episodes)")
    for name, s in results.items():
        print(f"{name:<14}{s['steps']:>8}{s['seconds']:>9.1f}{s['steps_per_s']:>9.1f}   {s['validation_line']}")
    write_report(args.out, None, {"encoder": described, "encoder_unchanged": unchanged, "steps": args.steps,
                                  "ppo": to_dict(ppo), "sim": to_dict(config.sim), "load_average": load,
                                  "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
