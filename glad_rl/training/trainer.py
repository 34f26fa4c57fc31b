"""The PPO loop: collect on the env's device, GAE, clipped-PPO epochs, adaptive lr, logs, checkpoints.

torchrl pieces: :class:`~torchrl.objectives.ClipPPOLoss` (objective, clipped value loss,
entropy bonus), :class:`~torchrl.objectives.value.GAE` (advantages / value targets), torchrl
loggers. Hand-written, each for a stated reason: the KL-adaptive learning rate
(:mod:`.adaptive_lr`, not in torchrl), the frozen-per-iteration observation normaliser
(:mod:`.normalizer`) and the lean collector (:mod:`glad_rl.collectors.rollout`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase, TensorDictSequential
from torchrl.envs import EnvBase
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from glad_rl.collectors import RolloutCollector, TorchRLRollouts
from glad_rl.modules import replay_gumbel_noise, update_batchnorm_stats
from glad_rl.training.adaptive_lr import AdaptiveKLSchedule, gaussian_kl
from glad_rl.training.checkpoint import load_checkpoint, save_checkpoint
from glad_rl.training.config import TrainConfig
from glad_rl.training.metrics import EpisodeTracker, rollout_metrics
from glad_rl.training.normalizer import RunningObsNorm


class NonFiniteError(RuntimeError):
    """A NaN/inf appeared in the observations or the losses; training stops without saving."""


class _ClipPPOLossKL(ClipPPOLoss):
    """ClipPPOLoss that keeps the current policy's distribution of the last call (for the exact KL)."""

    def _log_weight(self, tensordict, adv_shape):
        out = super()._log_weight(tensordict, adv_shape)
        self.last_dist = out[1]
        return out


class PPOTrainer:
    """Trains ``actor``/``critic`` on ``env`` with PPO; one instance per run.

    Args:
        cfg: the run configuration.
        env: torchrl env with ``batch_size=[num_envs]`` (from :func:`glad_rl.envs.make_env`).
        actor: ``ProbabilisticActor`` reading ``norm_keys["actor"][1]`` (the normalised
            proprioception) and the raw map; writes action, its log-prob and ``loc``/``scale``.
        critic: ``ValueOperator`` reading ``norm_keys["critic"][1]`` and the raw critic map.
        norm_keys: ``{"actor": (raw_key, normalised_key, dim), "critic": (...)}``: which
            observation each normaliser reads and where it writes.
        levels_owner: optional object whose ``levels`` attribute (tensor (num_envs,) int64) holds
            the curriculum levels (the base env); saved in / restored into checkpoints.
        logger: a torchrl logger (``log_scalar(name, value, step)``), or None.
        generators: extra ``torch.Generator`` s whose state goes into checkpoints (the env's).
        bn_map_key: map key fed to :func:`glad_rl.modules.update_batchnorm_stats` once per
            iteration after the update (None: the actor has no BatchNorm CNN).
    """

    def __init__(self, cfg: TrainConfig, env: EnvBase, actor: ProbabilisticTensorDictSequential,
                 critic: TensorDictModuleBase, norm_keys: dict, levels_owner=None, logger=None,
                 generators: dict[str, torch.Generator] | None = None, bn_map_key: str | None = "height_map"):
        cfg.validate()
        self.cfg, self.env, self.logger, self.levels_owner = cfg, env, logger, levels_owner
        self.device = env.device
        p = cfg.ppo
        (a_raw, a_norm, a_dim), (c_raw, c_norm, c_dim) = norm_keys["actor"], norm_keys["critic"]
        self.actor_norm = RunningObsNorm([a_raw], [a_norm], [(a_dim,)]).to(self.device)
        self.critic_norm = RunningObsNorm([c_raw], [c_norm], [(c_dim,)]).to(self.device)
        self.actor, self.critic = actor.to(self.device), critic.to(self.device)
        # The normaliser is the first module of the policy, so rollout and loss see the same inputs.
        self.policy = ProbabilisticTensorDictSequential(self.actor_norm, *actor.module,
                                                        return_composite=False)
        self.value_net = TensorDictSequential(self.critic_norm, critic)
        dist_module = actor.module[-1]  # the ProbabilisticTensorDictModule: distribution kwarg -> td key
        self._dist_keys = dict(zip(dist_module.dist_keys, dist_module.in_keys, strict=True))
        self.loss = _ClipPPOLossKL(
            self.policy, self.value_net, clip_epsilon=p.clip_epsilon, entropy_coeff=p.entropy_coeff,
            critic_coeff=p.value_coeff, loss_critic_type="l2", normalize_advantage=False,
            clip_value=p.clip_epsilon if p.clip_value else None, functional=False)
        self.gae = GAE(gamma=p.gamma, lmbda=p.lmbda, value_network=self.value_net, average_gae=False)
        # Actor and critic share the terrain encoder: deduplicate so each parameter is stepped once.
        params = list({id(q): q for q in [*actor.parameters(), *critic.parameters()]}.values())
        self.optimizer = torch.optim.Adam(params, lr=p.lr)
        self.lr_schedule = AdaptiveKLSchedule(self.optimizer, p.desired_kl, p.lr_min, p.lr_max)
        # GAE needs the next step's critic inputs only: drop the next step's actor observations.
        obs_keys = env.observation_spec.keys(True)
        actor_obs = [k for k in [a_raw, *actor.in_keys] if k in obs_keys and k not in critic.in_keys]
        if p.collector == "lean":
            self.collector = RolloutCollector(env, self.policy, p.steps_per_env,
                                              exclude_keys=[("next", k) for k in dict.fromkeys(actor_obs)])
        else:
            self.collector = TorchRLRollouts(env, self.policy, p.steps_per_env)
        self.minibatch_rng = torch.Generator(device=self.device)
        self.minibatch_rng.manual_seed(cfg.seed + 1)
        self.generators = dict(generators or {})
        self.bn_map_key = bn_map_key
        self.episodes = EpisodeTracker(env.batch_size[0], self.device)
        self.iteration = 0
        self.out = Path(cfg.out)

    # ------------------------------------------------------------------ one iteration
    def compute_loss(self, minibatch: TensorDictBase) -> TensorDictBase:
        """ClipPPOLoss on ``minibatch``, replaying the rollout's Gumbel draws (so the first ratio is 1)."""
        with replay_gumbel_noise(self.policy):
            return self.loss(minibatch)

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """GAE over the rollout ``batch`` (N, T), then ``epochs`` x ``minibatches`` clipped-PPO steps."""
        p = self.cfg.ppo
        with torch.no_grad():
            self.gae(batch)
            adv = batch.get("advantage")
            if p.normalize_advantage:  # over the whole rollout, as rsl_rl does
                batch.set("advantage", (adv - adv.mean()) / (adv.std() + 1e-8))
        flat = batch.reshape(-1)
        n = flat.shape[0]
        mb_size = n // p.minibatches
        if mb_size < 1:
            raise ValueError(f"{p.minibatches} minibatches need at least as many samples, got {n}")
        sums: dict[str, torch.Tensor] = {}
        steps = 0
        for _ in range(p.epochs):
            perm = torch.randperm(n, generator=self.minibatch_rng, device=self.device)
            for i in range(p.minibatches):
                mb = flat[perm[i * mb_size:(i + 1) * mb_size]]
                out = self.compute_loss(mb)
                total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                kl = gaussian_kl(mb.get(self._dist_keys["loc"]), mb.get(self._dist_keys["scale"]),
                                 self.loss.last_dist).detach()
                if not bool(torch.isfinite(total)):  # one sync per minibatch, shared with the KL below
                    losses = {k: float(v.detach()) for k, v in out.items() if k.startswith("loss")}
                    raise NonFiniteError(f"non-finite loss at iteration {self.iteration}: {losses}")
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                torch.nn.utils.clip_grad_norm_(self.optimizer.param_groups[0]["params"], p.max_grad_norm)
                self.optimizer.step()
                if p.adaptive_lr:
                    self.lr_schedule.step(float(kl))
                for k in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction"):
                    sums[k] = sums.get(k, 0.0) + out[k].detach()
                sums["kl"] = sums.get("kl", 0.0) + kl
                steps += 1
        del self.loss.last_dist
        stats = {k: float(v) / steps for k, v in sums.items()}
        stats["lr"] = self.lr_schedule.lr
        return stats

    def train_iteration(self) -> dict[str, float]:
        """Collect one rollout, update, fold the rollout into the normaliser; returns the logged metrics."""
        t0 = time.perf_counter()
        # Train mode for rollout and update alike (glad_rl.modules: the rollout stores its Gumbel draw
        # and BatchNorm always normalises with running statistics, so the first PPO ratio is 1).
        self.policy.train()
        self.value_net.train()
        batch = self.collector.rollout()
        metrics = rollout_metrics(batch, self.episodes)
        if not math.isfinite(metrics["obs_abs_max"]):
            raise NonFiniteError(f"non-finite observation in the rollout of iteration {self.iteration}")
        t1 = time.perf_counter()
        metrics.update(self.update(batch))
        # After the update, so the rollout and every loss pass of this iteration saw the same statistics.
        self.actor_norm.update(batch)
        self.critic_norm.update(batch)
        if self.bn_map_key is not None:
            update_batchnorm_stats(self.actor, batch.get(self.bn_map_key))
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        t2 = time.perf_counter()
        frames = batch.numel()
        metrics.update(collect_time_s=t1 - t0, update_time_s=t2 - t1, iteration_time_s=t2 - t0,
                       env_steps_per_s=frames / (t2 - t0))
        self.iteration += 1
        return metrics

    # ------------------------------------------------------------------ the loop
    def train(self, iterations: int | None = None, progress: bool = True,
              on_iteration: Callable[[int, dict], None] | None = None) -> str:
        """Run until ``iterations`` (total, default ``cfg.iterations``) are done.

        Returns ``"done"``, ``"interrupted"`` (Ctrl-C: checkpoint of the last finished iteration
        written) or ``"nan"`` (nothing written after the failure; the last good checkpoint stays).
        """
        from tqdm import tqdm

        total = self.cfg.iterations if iterations is None else iterations
        bar = tqdm(total=total, initial=self.iteration, disable=not progress, dynamic_ncols=True)
        boundary = self._snapshot()
        try:
            while self.iteration < total:
                metrics = self.train_iteration()
                self._log(metrics)
                bar.update(1)
                bar.set_postfix(ret=f"{metrics['episode_return']:.2f}", lvl=f"{metrics['terrain_level']:.2f}",
                                sps=f"{metrics['env_steps_per_s']:.0f}", kl=f"{metrics['kl']:.4f}")
                if not progress and (self.iteration % 10 == 0 or self.iteration == total):
                    # Without the bar (logs, batch jobs) a line every 10 iterations shows progress.
                    print(f"iter {self.iteration}/{total}  return {metrics['episode_return']:.3f}  "
                          f"ep_len {metrics['episode_length']:.1f}  "
                          f"level {metrics['terrain_level']:.2f}  steps/s {metrics['env_steps_per_s']:.0f}  "
                          f"kl {metrics['kl']:.4f}", flush=True)
                if on_iteration is not None:
                    on_iteration(self.iteration, metrics)
                if self.iteration % self.cfg.checkpoint_every == 0 or self.iteration == total:
                    self.save(self._snapshot())
                    # Episodes restart at each checkpoint so a resumed run sees exactly this env state.
                    self.restart_episodes()
                boundary = self._snapshot()
        except KeyboardInterrupt:
            self.save(boundary)
            bar.close()
            print(f"\ninterrupted: saved the state after iteration {boundary['iteration']} "
                  f"to {self.last_path}")
            return "interrupted"
        except NonFiniteError as err:
            bar.close()
            print(f"\nstopped: {err}; last good checkpoint: {self.last_path}")
            if self.logger is not None:
                self.logger.log_scalar("nan_stop", 1.0, step=self.iteration)
            return "nan"
        bar.close()
        return "done"

    def _log(self, metrics: dict[str, float]) -> None:
        if self.logger is None:
            return
        for k, v in metrics.items():
            self.logger.log_scalar(k, v, step=self.iteration)

    def restart_episodes(self) -> None:
        """Reset every env and the episode statistics (what a resumed run starts from)."""
        self.collector.reset()
        self.episodes.reset()

    # ------------------------------------------------------------------ checkpoints
    @property
    def last_path(self) -> Path:
        return self.out / "checkpoints" / "last.pt"

    def _snapshot(self) -> dict:
        """Everything a resumed run needs, cloned to host memory (plain tensors / dicts / str / ints)."""
        def cpu(sd):
            return {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in sd.items()}

        opt = self.optimizer.state_dict()
        opt_state = {i: cpu(s) for i, s in opt["state"].items()}
        rng = {"torch": torch.get_rng_state(), "minibatch": self.minibatch_rng.get_state(),
               "generators": {k: g.get_state() for k, g in self.generators.items()}}
        if torch.cuda.is_available():
            rng["torch_cuda"] = torch.cuda.get_rng_state_all()
        levels = None if self.levels_owner is None else self.levels_owner.levels.detach().cpu().clone()
        return {"encoder": self.cfg.encoder, "stage": self.cfg.stage, "iteration": self.iteration,
                "action_dim": int(self.env.action_spec.shape[-1]),
                "config": self.cfg.to_dict(), "actor": cpu(self.actor.state_dict()),
                "critic": cpu(self.critic.state_dict()), "actor_norm": cpu(self.actor_norm.state_dict()),
                "critic_norm": cpu(self.critic_norm.state_dict()),
                "optimizer": {"state": opt_state, "param_groups": opt["param_groups"]},
                "curriculum_levels": levels, "rng": rng}

    def save(self, snapshot: dict | None = None) -> Path:
        """Write ``iter_XXXXXX.pt`` and ``last.pt`` under ``<out>/checkpoints``."""
        snapshot = self._snapshot() if snapshot is None else snapshot
        path = save_checkpoint(snapshot, self.out / "checkpoints" / f"iter_{snapshot['iteration']:06d}.pt")
        save_checkpoint(snapshot, self.last_path)
        return path

    def load_policy_weights(self, state: dict) -> None:
        """Actor, critic and normaliser weights only (``--init-from``: stage 2 from stage 1)."""
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_norm.load_state_dict(state["actor_norm"])
        self.critic_norm.load_state_dict(state["critic_norm"])

    def init_from(self, path: str) -> None:
        """Start from another run's policy (fresh optimiser, iteration 0, fresh curriculum)."""
        self.load_policy_weights(load_checkpoint(path, encoder=self.cfg.encoder))

    def resume(self, path: str) -> None:
        """Continue the run saved at ``path`` exactly: weights, optimiser, lr, RNGs, curriculum, iteration."""
        state = load_checkpoint(path, encoder=self.cfg.encoder)
        self.load_policy_weights(state)
        opt = state["optimizer"]
        self.optimizer.load_state_dict({"state": opt["state"], "param_groups": opt["param_groups"]})
        rng = state["rng"]
        torch.set_rng_state(rng["torch"])
        if "torch_cuda" in rng and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(rng["torch_cuda"])
        self.minibatch_rng.set_state(rng["minibatch"])
        for k, g in self.generators.items():
            if k not in rng["generators"]:
                raise ValueError(f"checkpoint {path!r} has no state for generator {k!r}")
            g.set_state(rng["generators"][k])
        if self.levels_owner is not None and state["curriculum_levels"] is not None:
            self.levels_owner.levels = state["curriculum_levels"].to(self.device)
        self.iteration = int(state["iteration"])
        self.restart_episodes()
