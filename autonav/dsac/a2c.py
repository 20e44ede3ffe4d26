"""Synchronous advantage actor-critic for the DSAC agent: the seed's A3C baseline (§3.4), CleanRL-style.

Why not SB3's ``A2C``: its policies map one observation to one action distribution through one network,
while this agent routes every env to its scene's head and, trajectory-aware, carries an LSTM state per env
with episode masks; SB3's A2C has no recurrent policies (sb3-contrib has recurrent PPO only). The loop
below is the algorithm in the seed's form instead, top to bottom:

1. ``num_envs`` envs (:class:`TargetEnv`), env ``i`` playing its share of the fixed targets in turn (the seed:
   one thread per scene-target pair), each episode from a random start;
2. a rollout of ``num_steps`` steps (A3C's t_max) from every env, the network run with gradients, the LSTM
   state carried across steps and reset by the episode-start masks, and BPTT over the rollout;
3. the seed's target-driven reward (§3.1): ``r_t = -0.01`` per step, ``+10`` on reaching the target;
4. n-step returns ``R_t = r_t + gamma R_{t+1}``, bootstrapped from ``V`` after the rollout, cut at episode
   ends and, at a time-limit truncation, continued with ``V`` of the state the agent was cut off in (SB3's
   rule), i.e. :func:`autonav.rl.gae.compute_gae` with ``lambda = 1``;
5. the loss ``-log pi(a_t) A_t + c_v (R_t - V_t)^2 - c_e H(pi)`` with ``A_t = R_t - V_t`` (no gradient through
   ``A_t``), one Adam step, gradients clipped, absent scenes' heads untouched.

The vector env is SB3's ``DummyVecEnv`` (same-step autoreset, the last observation in ``terminal_observation``).
The loop is a :class:`~autonav.utils.training.TrainingLoop`: ``a2c/checkpoint.pt`` holds the network, the
optimiser and the env-step count, and a resumed run continues from the last update with fresh episodes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from autonav.dsac.config import DSACA2CConfig
from autonav.dsac.model import GOAL_KEYS, VIEW_KEYS, SiameseActorCritic, clear_absent_heads, images_of
from autonav.dsac.targets import SceneSims, Target, draw_start, episode_to
from autonav.envs import ImageNavConfig, ImageNavEnv
from autonav.rl.gae import compute_gae
from autonav.utils.training import TrainingLoop

KIND = "dsac-a2c"
_SALT = 70_001


def slot_targets(env_index: int, num_envs: int, num_targets: int) -> list[int]:
    """The targets env ``env_index`` plays in turn: every ``num_envs``-th one, or one (``i mod K``) when there
    are more envs than targets."""
    if num_envs >= num_targets:
        return [env_index % num_targets]
    return list(range(env_index, num_targets, num_envs))


class TargetEnv(gym.Env):
    """ImageNav to fixed targets: each episode the next of this env's targets, from a random start, with the
    seed's target-driven reward; the observation adds the head (``scene``) and the ``target`` index."""

    metadata = {"render_modes": []}

    def __init__(self, env_config: ImageNavConfig, targets: Sequence[Target], scenes: Sequence[str],
                 mine: Sequence[int], min_distance: float, max_distance: float, success_reward: float,
                 step_reward: float, seed: int) -> None:
        self.env = ImageNavEnv(dataclasses.replace(env_config, max_simulators=max(env_config.max_simulators,
                                                                                  len(scenes))), split="train")
        self.targets, self.scenes, self.mine = list(targets), list(scenes), list(mine)
        self.min_distance, self.max_distance = min_distance, max_distance
        self.success_reward, self.step_reward = success_reward, step_reward
        self.rng = np.random.default_rng(seed)
        self.sims = SceneSims(env_config.sim)
        self.turn = 0
        self.action_space = self.env.action_space
        self.observation_space = spaces.Dict({**self.env.observation_space.spaces,
                                              "scene": spaces.Discrete(len(self.scenes)),
                                              "target": spaces.Discrete(len(self.targets))})
        self._current = self.mine[0]

    def _extra(self, obs: dict[str, Any]) -> dict[str, Any]:
        target = self.targets[self._current]
        return {**obs, "scene": np.int64(self.scenes.index(target.scene_id)), "target": np.int64(self._current)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self._current = self.mine[self.turn % len(self.mine)]
        self.turn += 1
        target = self.targets[self._current]
        sim = self.sims(target.scene_id)
        start = draw_start(sim, target, self.min_distance, self.max_distance, self.rng)
        episode = episode_to(target, start, f"a2c-{self._current}-{self.turn}", sim, self._current)
        obs, info = self.env.reset(options={"episode": episode})
        return self._extra(obs), info

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        obs, _, terminated, truncated, info = self.env.step(action)
        reward = self.step_reward + (self.success_reward if info["success"] else 0.0)  # seed §3.1
        return self._extra(obs), float(reward), terminated, truncated, info

    def close(self) -> None:
        self.env.close()
        self.sims.close()


def make_envs(env_config: ImageNavConfig, targets: Sequence[Target], scenes: Sequence[str], cfg: DSACA2CConfig,
              min_distance: float, max_distance: float, seed: int) -> Any:
    """SB3's ``DummyVecEnv`` of ``cfg.num_envs`` :class:`TargetEnv` (step 1 of the module docstring)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    def factory(i: int) -> Callable[[], TargetEnv]:
        return lambda: TargetEnv(env_config, targets, scenes, slot_targets(i, cfg.num_envs, len(targets)),
                                 min_distance, max_distance, cfg.success_reward, cfg.step_reward,
                                 seed=int(np.random.SeedSequence([seed, _SALT, i]).generate_state(1)[0]))

    return DummyVecEnv([factory(i) for i in range(cfg.num_envs)])


class A2CTrainer:
    """Steps 2-5 of the module docstring; ``validate(iteration)`` is called every ``validate_every`` updates
    and at the end, with :attr:`env_steps` the training env steps so far."""

    def __init__(self, model: SiameseActorCritic, envs: Any, cfg: DSACA2CConfig, folder: Path,
                 validate: Callable[[int], dict[str, float]] | None = None, progress: bool = False,
                 writer: Any = None) -> None:
        self.model, self.envs, self.cfg = model, envs, cfg
        self.optimizer = torch.optim.Adam(model.trainable_parameters(), lr=cfg.lr)
        per_update = cfg.num_envs * cfg.num_steps
        self.loop = TrainingLoop(KIND, folder / "checkpoint.pt", max(1, -(-cfg.total_steps // per_update)),
                                 log_every=cfg.log_every, checkpoint_every=cfg.checkpoint_every,
                                 validate_every=cfg.validate_every, progress=progress, desc="a2c", writer=writer)
        self.validate_fn = validate
        self.env_steps = 0
        self.obs: dict[str, np.ndarray] | None = None
        self.state = model.initial_state(cfg.num_envs)
        self.masks = torch.zeros(cfg.num_envs)
        self.episodes: list[dict[str, float]] = []

    def run(self) -> dict[str, Any]:
        self.loop.resume(self._load)
        self.loop.run(self.step, self._state, validate=self._validate if self.validate_fn else None)
        return {**self.loop.last, "updates": self.loop.iteration, "env_steps": self.env_steps}

    def _validate(self, iteration: int) -> dict[str, float]:
        assert self.validate_fn is not None
        return {"env_steps": float(self.env_steps), **self.validate_fn(iteration)}

    def _state(self) -> dict[str, Any]:
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "env_steps": self.env_steps}

    def _load(self, state: dict[str, Any]) -> None:
        from autonav.retrain.agent import check_weights

        check_weights(self.model, state["model"], "dsac network", str(self.loop.path))
        self.optimizer.load_state_dict(state["optimizer"])
        self.env_steps = int(state["env_steps"])

    def _forward(self, obs: dict[str, np.ndarray], state: torch.Tensor, masks: torch.Tensor) -> Any:
        model = self.model
        fused = model.fuse(model.embed(images_of(obs, VIEW_KEYS)), model.embed(images_of(obs, GOAL_KEYS)))
        return model.heads_step(fused, torch.as_tensor(obs["scene"]).long(), state, masks)

    def step(self) -> dict[str, float]:
        cfg, model = self.cfg, self.model
        model.train()
        if self.obs is None:  # a new or resumed run: fresh episodes everywhere
            self.obs = self.envs.reset()
            self.state, self.masks = model.initial_state(cfg.num_envs), torch.zeros(cfg.num_envs)
        state = self.state.detach()
        logps, values, entropies, rewards, masks, boots, scenes = [], [], [], [], [], [], []
        for _ in range(cfg.num_steps):
            out = self._forward(self.obs, state, self.masks)
            dist = torch.distributions.Categorical(logits=out.logits)
            action = dist.sample()
            scenes.append(torch.as_tensor(self.obs["scene"]).long())
            self.obs, reward, done, infos = self.envs.step(action.numpy())
            logps.append(dist.log_prob(action))
            entropies.append(dist.entropy())
            values.append(out.value)
            masks.append(self.masks)
            rewards.append(torch.as_tensor(reward, dtype=torch.float32))
            boots.append(self._truncation_values(done, infos, out.state))
            state, self.masks = out.state, torch.as_tensor(1.0 - done, dtype=torch.float32)
            self.episodes += [{"success": float(i["success"]), "steps": float(i["steps"]), "spl": float(i["spl"])}
                              for i, d in zip(infos, done) if d]
        self.env_steps += cfg.num_envs * cfg.num_steps
        with torch.no_grad():
            last_value = self._forward(self.obs, state, self.masks).value
        value = torch.stack(values)
        gae = compute_gae(torch.stack(rewards), value.detach(), torch.stack(masks), last_value, self.masks,
                          cfg.gamma, 1.0, bootstrap=torch.stack(boots))
        advantage = gae.returns - value.detach()
        policy_loss = -(torch.stack(logps) * advantage).mean()
        value_loss = (gae.returns - value).pow(2).mean()
        entropy = torch.stack(entropies).mean()
        loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.trainable_parameters(), cfg.grad_clip)
        clear_absent_heads(model, torch.cat(scenes))
        self.optimizer.step()
        self.state = state.detach()
        done_eps, self.episodes = self.episodes, []
        window = {k: float(np.mean([e[k] for e in done_eps])) for k in ("success", "steps", "spl")} if done_eps else {}
        return {"loss": float(loss.detach()), "policy_loss": float(policy_loss.detach()),
                "value_loss": float(value_loss.detach()),
                "entropy": float(entropy.detach()), "env_steps": float(self.env_steps), **window}

    @torch.no_grad()
    def _truncation_values(self, done: np.ndarray, infos: Sequence[dict[str, Any]],
                           state: torch.Tensor) -> torch.Tensor:
        """``V`` of the last observation of every env cut off by the time limit (0 elsewhere)."""
        boot = torch.zeros(len(infos))
        cut = [i for i, (d, info) in enumerate(zip(done, infos)) if d and info.get("TimeLimit.truncated", False)]
        if cut:
            keys = infos[cut[0]]["terminal_observation"]
            last = {k: np.stack([infos[i]["terminal_observation"][k] for i in cut]) for k in keys}
            out = self._forward(last, state[cut].detach(), torch.ones(len(cut)))
            boot[cut] = out.value
        return boot


__all__ = ["A2CTrainer", "KIND", "TargetEnv", "make_envs", "slot_targets"]
