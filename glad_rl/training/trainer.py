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
from glad_rl.modules import compile_networks, replay_gumbel_noise, set_autocast, update_batchnorm_stats
from glad_rl.training.adaptive_lr import AdaptiveKLSchedule, gaussian_kl
from glad_rl.training.checkpoint import (
    iteration_checkpoint_name,
    load_checkpoint,
    prune_checkpoints,
    save_checkpoint,
)
from glad_rl.training.config import TrainConfig
from glad_rl.training.distributed import Distributed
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
        curriculum: optional :class:`~glad_rl.envs.transforms.TerrainCurriculum` of ``env``; its
            promotions / demotions per iteration are logged.
        dist: this process's rank in a data-parallel run (:mod:`.distributed`); default: one process.
            Every rank builds its own trainer on its own envs; rank 0's parameters are broadcast here.
    """

    def __init__(self, cfg: TrainConfig, env: EnvBase, actor: ProbabilisticTensorDictSequential,
                 critic: TensorDictModuleBase, norm_keys: dict, levels_owner=None, logger=None,
                 generators: dict[str, torch.Generator] | None = None, bn_map_key: str | None = "height_map",
                 curriculum=None, dist: Distributed | None = None):
        cfg.validate()
        self.cfg, self.env, self.logger, self.levels_owner = cfg, env, logger, levels_owner
        self.curriculum = curriculum
        self.dist = Distributed() if dist is None else dist
        self.device = env.device
        p = cfg.ppo
        (a_raw, a_norm, a_dim), (c_raw, c_norm, c_dim) = norm_keys["actor"], norm_keys["critic"]
        self.actor_norm = RunningObsNorm([a_raw], [a_norm], [(a_dim,)]).to(self.device)
        self.critic_norm = RunningObsNorm([c_raw], [c_norm], [(c_dim,)]).to(self.device)
        self.actor, self.critic = actor.to(self.device), critic.to(self.device)
        if p.amp:
            set_autocast(self.actor, torch.bfloat16)
            set_autocast(self.critic, torch.bfloat16)
        if p.compile:
            compile_networks(self.actor, self.critic)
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
        self.minibatch_rng.manual_seed(cfg.seed + self.dist.rank + 1)
        self.generators = dict(generators or {})
        self.bn_map_key = bn_map_key
        self.episodes = EpisodeTracker(env.batch_size[0], self.device)
        self.iteration = 0
        self.out = Path(cfg.out)
        self._stop_requested = False
        self.sync_replicas()

    # ------------------------------------------------------------------ data parallel
    def _replicated(self) -> dict[str, torch.Tensor]:
        """Every tensor that must be identical on all ranks: parameters and buffers of the modules."""
        named = {}
        modules = {"actor": self.actor, "critic": self.critic, "actor_norm": self.actor_norm,
                   "critic_norm": self.critic_norm}
        for prefix, module in modules.items():
            for k, v in module.state_dict(keep_vars=True).items():
                if torch.is_tensor(v):
                    named[f"{prefix}.{k}"] = v
        return named

    def sync_replicas(self) -> None:
        """Copy rank 0's parameters and buffers to every rank (after building or loading weights)."""
        self.dist.broadcast_(self._replicated().values())

    def request_stop(self) -> None:
        """Ask the run to stop after the current iteration, saving a checkpoint (safe in a signal
        handler). The decision is collective: every rank stops when any rank asked."""
        self._stop_requested = True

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
            if p.normalize_advantage:  # over the whole rollout (all ranks'), as rsl_rl does
                mean, std = self.dist.mean_std(adv)
                batch.set("advantage", (adv - mean) / (std + 1e-8))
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
                # One collective and one host sync per minibatch: the mean KL over ranks (so every rank
                # adapts the lr alike) and whether any rank's loss is non-finite (so all stop together).
                nonfinite = (~torch.isfinite(total.detach())).to(kl.dtype)
                kl_sum, bad = self.dist.sum_(torch.stack([kl, nonfinite])).tolist()
                kl = kl_sum / self.dist.world_size
                if bad > 0:
                    losses = {k: float(v.detach()) for k, v in out.items() if k.startswith("loss")}
                    raise NonFiniteError(f"non-finite loss at iteration {self.iteration} "
                                         f"(rank {self.dist.rank}'s losses: {losses})")
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                params = self.optimizer.param_groups[0]["params"]
                self.dist.average_gradients_(params)
                torch.nn.utils.clip_grad_norm_(params, p.max_grad_norm)
                self.optimizer.step()
                if p.adaptive_lr:
                    self.lr_schedule.step(kl)
                for k in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction"):
                    sums[k] = sums.get(k, 0.0) + out[k].detach()
                sums["kl"] = sums.get("kl", 0.0) + kl
                steps += 1
        del self.loss.last_dist
        keys = [k for k in sums if k != "kl"]  # the KL is already the mean over ranks
        means = self.dist.sum_(torch.stack([sums[k] for k in keys])) / self.dist.world_size
        stats = dict(zip(keys, (means / steps).tolist(), strict=True))
        stats["kl"] = sums["kl"] / steps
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
        counts = {}
        if self.curriculum is not None:
            promotions, demotions = self.curriculum.pop_move_counts().to(self.device)
            counts = {"curriculum_promotions": promotions, "curriculum_demotions": demotions}
        metrics = rollout_metrics(batch, self.episodes, self.dist, counts)
        if not math.isfinite(metrics["obs_abs_max"]):
            raise NonFiniteError(f"non-finite observation in the rollout of iteration {self.iteration}")
        t1 = time.perf_counter()
        metrics.update(self.update(batch))
        # After the update, so the rollout and every loss pass of this iteration saw the same statistics.
        # A data-parallel run pools every rank's samples, so the replicas' statistics stay identical.
        reducer = self.dist.sum_ if self.dist.active else None
        self.actor_norm.update(batch, reducer)
        self.critic_norm.update(batch, reducer)
        if self.bn_map_key is not None:
            with self.dist.global_batch_norm(self.actor):
                update_batchnorm_stats(self.actor, batch.get(self.bn_map_key))
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        t2 = time.perf_counter()
        frames = batch.numel() * self.dist.world_size  # the ranks run in step (the update's collectives)
        metrics.update(collect_time_s=t1 - t0, update_time_s=t2 - t1, iteration_time_s=t2 - t0,
                       env_steps_per_s=frames / (t2 - t0))
        self.iteration += 1
        return metrics

    # ------------------------------------------------------------------ the loop
    def train(self, iterations: int | None = None, progress: bool = True,
              on_iteration: Callable[[int, dict], None] | None = None) -> str:
        """Run until ``iterations`` (total, default ``cfg.iterations``) are done.

        Returns ``"done"``, ``"interrupted"`` (Ctrl-C in a single process, or :meth:`request_stop`:
        checkpoint of the last finished iteration written, nothing when no iteration finished) or
        ``"nan"`` (nothing written after the failure; the last good checkpoint stays). Ranks of a
        distributed run return the same status at the same iteration; only rank 0 prints, logs and writes.
        """
        from tqdm import tqdm

        total = self.cfg.iterations if iterations is None else iterations
        main = self.dist.is_main
        bar = tqdm(total=total, initial=self.iteration, disable=not (progress and main), dynamic_ncols=True)
        # A single process keeps a snapshot of every finished iteration, because Ctrl-C may land anywhere
        # (in a checkpoint write too). Ranks of a distributed run stop only between iterations, together
        # (request_stop), so need none.
        start = self.iteration
        boundary = None if self.dist.active else self._snapshot()
        try:
            while self.iteration < total:
                metrics = self.train_iteration()
                self._log(metrics)
                bar.update(1)
                bar.set_postfix(ret=f"{metrics['episode_return']:.2f}", lvl=f"{metrics['terrain_level']:.2f}",
                                sps=f"{metrics['env_steps_per_s']:.0f}", kl=f"{metrics['kl']:.4f}")
                if not progress and main and (self.iteration % 10 == 0 or self.iteration == total):
                    # Without the bar (logs, batch jobs) a line every 10 iterations shows progress.
                    print(f"iter {self.iteration}/{total}  return {metrics['episode_return']:.3f}  "
                          f"ep_len {metrics['episode_length']:.1f}  "
                          f"level {metrics['terrain_level']:.2f}  steps/s {metrics['env_steps_per_s']:.0f}  "
                          f"kl {metrics['kl']:.4f}", flush=True)
                if on_iteration is not None:
                    on_iteration(self.iteration, metrics)
                saved = self.iteration % self.cfg.checkpoint_every == 0 or self.iteration == total
                if saved:
                    self.dist.check_replicas_equal(self._replicated())
                snapshot = self._snapshot() if saved or boundary is not None else None
                boundary = snapshot  # before the write: an interrupt during it saves this iteration
                if saved:
                    self.save(snapshot)
                    if self.cfg.exact_resume:  # a resumed run then starts from exactly this env state
                        self.restart_episodes()
                if self.dist.any(self._stop_requested):
                    if not saved:
                        self.save(self._snapshot() if snapshot is None else snapshot)
                    self._say(f"\ninterrupted: saved the state after iteration {self.iteration} "
                              f"to {self.last_path}")
                    bar.close()
                    return "interrupted"
        except KeyboardInterrupt:
            bar.close()
            if boundary is None:  # a rank of a distributed run: the others cannot follow mid-iteration
                raise
            if boundary["iteration"] == start:
                print(f"\ninterrupted before iteration {start + 1} finished: nothing saved")
                return "interrupted"
            self.save(boundary)
            print(f"\ninterrupted: saved the state after iteration {boundary['iteration']} "
                  f"to {self.last_path}")
            return "interrupted"
        except NonFiniteError as err:
            bar.close()
            self._say(f"\nstopped: {err}; last good checkpoint: {self.last_path}")
            if self.logger is not None:
                self.logger.log_scalar("nan_stop", 1.0, step=self.iteration)
            return "nan"
        bar.close()
        return "done"

    def _say(self, text: str) -> None:
        if self.dist.is_main:
            print(text, flush=True)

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

    def _module_extra_states(self) -> dict[str, dict]:
        """The modules' non-tensor state by ``"actor." / "critic."`` state-dict key: GLAD's Gumbel
        generators (per device), which are per rank, not replicated."""
        return {f"{prefix}.{k}": v for prefix, module in (("actor", self.actor), ("critic", self.critic))
                for k, v in module.state_dict().items() if k.endswith("_extra_state")}

    def _rank_state(self) -> dict:
        """This rank's own state: RNG streams, Gumbel generators and curriculum levels (host copies)."""
        rng = {"torch": torch.get_rng_state(), "minibatch": self.minibatch_rng.get_state(),
               "generators": {k: g.get_state() for k, g in self.generators.items()}}
        if self.device.type == "cuda":
            rng["torch_cuda"] = torch.cuda.get_rng_state(self.device)
        levels = None if self.levels_owner is None else self.levels_owner.levels.detach().cpu().clone()
        return {"rng": rng, "curriculum_levels": levels, "module_extra_state": self._module_extra_states()}

    def _snapshot(self) -> dict:
        """Everything a resumed run needs, cloned to host memory (plain tensors / dicts / str / ints).

        Collective in a distributed run (rank 0 gathers every rank's :meth:`_rank_state`); the other
        ranks get only ``{"iteration": ...}``, since only rank 0 writes.
        """
        def cpu(sd):
            return {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in sd.items()}

        own = self._rank_state()
        rank_states = self.dist.gather_objects(own)
        if not self.dist.is_main:
            return {"iteration": self.iteration}
        opt = self.optimizer.state_dict()
        opt_state = {i: cpu(s) for i, s in opt["state"].items()}
        return {"encoder": self.cfg.encoder, "stage": self.cfg.stage, "iteration": self.iteration,
                "action_dim": int(self.env.action_spec.shape[-1]),
                "config": self.cfg.to_dict(), "actor": cpu(self.actor.state_dict()),
                "critic": cpu(self.critic.state_dict()), "actor_norm": cpu(self.actor_norm.state_dict()),
                "critic_norm": cpu(self.critic_norm.state_dict()),
                "optimizer": {"state": opt_state, "param_groups": opt["param_groups"]},
                "curriculum_levels": own["curriculum_levels"], "rng": own["rng"],
                "world_size": self.dist.world_size, "rank_states": rank_states}

    def save(self, snapshot: dict | None = None) -> Path | None:
        """Write ``iter_XXXXXX.pt`` and ``last.pt`` under ``<out>/checkpoints`` (rank 0; others: None),
        then drop the iteration checkpoints ``cfg.keep_last`` / ``cfg.keep_every`` do not keep
        (:func:`~glad_rl.training.checkpoint.prune_checkpoints`)."""
        snapshot = self._snapshot() if snapshot is None else snapshot
        if not self.dist.is_main:
            return None
        directory = self.out / "checkpoints"
        path = save_checkpoint(snapshot, directory / iteration_checkpoint_name(snapshot["iteration"]))
        save_checkpoint(snapshot, self.last_path)
        prune_checkpoints(directory, snapshot["iteration"], self.cfg.keep_last, self.cfg.keep_every)
        return path

    def load_policy_weights(self, state: dict, extra_states: dict[str, dict] | None = None) -> None:
        """Actor, critic and normaliser weights only (``--init-from``: stage 2 from stage 1).

        ``extra_states`` (see :meth:`_module_extra_states`) replace the checkpoint's (rank 0's) Gumbel
        generator states: a rank other than 0 keeps its own stream.
        """
        sds = {"actor": dict(state["actor"]), "critic": dict(state["critic"])}
        for key, value in (extra_states or {}).items():
            prefix, k = key.split(".", 1)
            sds[prefix][k] = value
        self.actor.load_state_dict(sds["actor"])
        self.critic.load_state_dict(sds["critic"])
        self.actor_norm.load_state_dict(state["actor_norm"])
        self.critic_norm.load_state_dict(state["critic_norm"])

    def init_from(self, path: str) -> None:
        """Start from another run's policy (fresh optimiser, iteration 0, fresh curriculum)."""
        own = None if self.dist.is_main else self._module_extra_states()
        self.load_policy_weights(load_checkpoint(path, encoder=self.cfg.encoder), own)
        self.sync_replicas()

    def resume(self, path: str) -> None:
        """Continue the run saved at ``path``: weights, optimiser, lr, RNGs, curriculum, iteration.

        Exact when the run had as many ranks as this one (one, or N under torchrun). A checkpoint of N
        ranks resumes on M: the replicated state (weights, optimiser, lr, normalisers, iteration) is
        always exact; ranks below min(N, M) continue their own saved RNG streams, Gumbel draws and
        curriculum levels; ranks from N on keep the fresh ones they were built with (seed + rank,
        initial levels); saved ranks from M on are dropped.
        """
        state = load_checkpoint(path, encoder=self.cfg.encoder)
        saved = state.get("rank_states") or [{k: state[k] for k in ("rng", "curriculum_levels")}]
        own = saved[self.dist.rank] if self.dist.rank < len(saved) else None
        # A rank without saved state keeps its own fresh Gumbel stream rather than rank 0's.
        extra = self._module_extra_states() if own is None else own.get("module_extra_state")
        self.load_policy_weights(state, extra)
        opt = state["optimizer"]
        self.optimizer.load_state_dict({"state": opt["state"], "param_groups": opt["param_groups"]})
        if self.dist.is_main and len(saved) != self.dist.world_size:
            print(f"resuming a {len(saved)}-rank checkpoint on {self.dist.world_size} rank(s): weights, "
                  "optimiser and normalisers are exact; per-rank RNG streams and curriculum levels are kept "
                  f"for ranks < {min(len(saved), self.dist.world_size)} only", flush=True)
        if own is not None:
            self._load_rank_state(own, path)
        self.iteration = int(state["iteration"])
        self.sync_replicas()
        self.restart_episodes()

    def _load_rank_state(self, own: dict, path: str) -> None:
        rng = own["rng"]
        torch.set_rng_state(rng["torch"])
        cuda_state = rng.get("torch_cuda")
        if isinstance(cuda_state, list | tuple):  # older checkpoints: every device's state
            if torch.cuda.is_available():
                torch.cuda.set_rng_state_all(cuda_state)
        elif cuda_state is not None and self.device.type == "cuda":
            torch.cuda.set_rng_state(cuda_state, self.device)
        self.minibatch_rng.set_state(rng["minibatch"])
        for k, g in self.generators.items():
            if k not in rng["generators"]:
                raise ValueError(f"checkpoint {path!r} has no state for generator {k!r}")
            g.set_state(rng["generators"][k])
        levels = own["curriculum_levels"]
        if self.levels_owner is not None and levels is not None:
            here = tuple(self.levels_owner.levels.shape)
            if tuple(levels.shape) != here:
                raise ValueError(f"checkpoint {path!r} holds curriculum levels of shape "
                                 f"{tuple(levels.shape)}, this run has {here}")
            self.levels_owner.levels = levels.to(self.device)
