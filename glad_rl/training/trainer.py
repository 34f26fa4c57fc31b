"""The PPO loop: collect on the env's device, GAE, clipped-PPO epochs, adaptive lr, logs; the trainer's
state in and out (:meth:`PPOTrainer.state_dict` / :meth:`PPOTrainer.load_state_dict`), written to files by
:mod:`.checkpoint`.

torchrl pieces: :class:`~torchrl.objectives.ClipPPOLoss` (objective, clipped value loss,
entropy bonus), :class:`~torchrl.objectives.value.GAE` (advantages / value targets),
:class:`~torchrl.objectives.KLAdaptiveLR` (rsl_rl's schedule, fed the exact Gaussian KL of :mod:`.kl`),
torchrl loggers. Hand-written, each for a stated reason: the frozen-per-iteration observation normaliser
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
from torch import nn
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.objectives import ClipPPOLoss, KLAdaptiveLR
from torchrl.objectives.value import GAE

from glad_rl.collectors import make_collector
from glad_rl.modules import compile_networks, replay_gumbel_noise, set_autocast, update_batchnorm_stats
from glad_rl.training.checkpoint import (
    extra_states,
    last_checkpoint_path,
    load_checkpoint,
    write_run_checkpoint,
)
from glad_rl.training.config import TrainConfig
from glad_rl.training.distributed import Distributed
from glad_rl.training.kl import gaussian_kl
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
        logger: a torchrl logger (``log_scalar(name, value, step)``), or None.
        bn_map_key: map key fed to :func:`glad_rl.modules.update_batchnorm_stats` once per
            iteration after the update (None: the actor has no BatchNorm CNN).
        curriculum: optional :class:`~glad_rl.envs.curriculum.TerrainCurriculum` of ``env``; its
            promotions / demotions per iteration are logged.
        dist: this process's rank in a data-parallel run (:mod:`.distributed`); default: one process.
            Every rank builds its own trainer on its own envs; rank 0's parameters are broadcast here.

    :meth:`state_dict` composes the trainer's state from its parts' state dicts (actor, critic,
    normalisers, optimiser, each env layer: its generators and terrain levels), its random streams and
    the iteration; :mod:`.checkpoint` writes and reads it as a file.
    """

    def __init__(self, cfg: TrainConfig, env: EnvBase, actor: ProbabilisticTensorDictSequential,
                 critic: TensorDictModuleBase, norm_keys: dict, logger=None,
                 bn_map_key: str | None = "height_map", curriculum=None, dist: Distributed | None = None):
        cfg.validate()
        self.cfg, self.env, self.logger = cfg, env, logger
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
        self.lr_schedule = KLAdaptiveLR(self.optimizer, p.desired_kl, min_lr=p.lr_min, max_lr=p.lr_max)
        # GAE needs the next step's critic inputs only: the lean collector drops the next step's actor
        # observations.
        obs_keys = env.observation_spec.keys(True)
        actor_obs = [k for k in [a_raw, *actor.in_keys] if k in obs_keys and k not in critic.in_keys]
        self.collector = make_collector(p.collector, env, self.policy, p.steps_per_env,
                                        exclude_keys=[("next", k) for k in dict.fromkeys(actor_obs)])
        self.minibatch_rng = torch.Generator(device=self.device)
        self.minibatch_rng.manual_seed(cfg.seed + self.dist.rank + 1)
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
            explained = self._explained_variance(batch)
            adv = batch.get("advantage")
            if p.normalize_advantage:  # over the whole rollout (all ranks'), as rsl_rl does
                mean, std = self.dist.mean_std(adv)
                batch.set("advantage", (adv - mean) / (std + 1e-8))
        # The losses read the step's own entries only (GAE has turned "next" into advantage and value
        # target): the minibatch gathers copy half as much without it.
        flat = batch.exclude("next").reshape(-1)
        n = flat.shape[0]
        mb_size = n // p.minibatches
        if mb_size < 1:
            raise ValueError(f"{p.minibatches} minibatches need at least as many samples, got {n}")
        sums: dict[str, torch.Tensor] = {}
        lrs: list[float] = []  # the rate each minibatch's step used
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
                # adapts the lr alike) and whether any rank's loss or KL is non-finite (so all stop together).
                nonfinite = (~(torch.isfinite(total.detach()) & torch.isfinite(kl))).to(kl.dtype)
                kl_sum, bad = self.dist.sum_(torch.stack([kl, nonfinite])).tolist()
                kl = kl_sum / self.dist.world_size
                if bad > 0:
                    losses = {k: float(v.detach()) for k, v in out.items() if k.startswith("loss")}
                    raise NonFiniteError(f"non-finite loss or KL at iteration {self.iteration} "
                                         f"(rank {self.dist.rank}'s losses: {losses}, KL {kl})")
                self.optimizer.zero_grad(set_to_none=True)
                total.backward()
                params = self.optimizer.param_groups[0]["params"]
                self.dist.average_gradients_(params)
                torch.nn.utils.clip_grad_norm_(params, p.max_grad_norm)
                lrs.append(self.optimizer.param_groups[0]["lr"])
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
        stats["lr"] = self.optimizer.param_groups[0]["lr"]  # after the update: the next iteration's start
        # The adaptive schedule moves the rate every minibatch: what this update's steps used.
        stats.update(lr_mean=sum(lrs) / len(lrs), lr_min=min(lrs), lr_max=max(lrs),
                     value_explained_variance=explained)
        return stats

    def _explained_variance(self, batch: TensorDictBase) -> float:
        """The critic's fit on the fresh rollout, before the update: ``1 - Var(target - value) / Var(target)``
        over GAE's value targets (1: exact, 0: no better than their mean, below 0: worse)."""
        gae = self.gae.tensor_keys
        target, value = batch.get(gae.value_target), batch.get(gae.value)
        _, err_std = self.dist.mean_std(target - value)
        _, target_std = self.dist.mean_std(target)
        return float(1.0 - err_std.square() / target_std.square().clamp_min(1e-12))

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
        boundary = None if self.dist.active else self.state_dict()
        try:
            while self.iteration < total:
                metrics = self.train_iteration()
                self._log(metrics)
                bar.update(1)
                bar.set_postfix(progress_fields(metrics, short=True))
                if not progress and main and (self.iteration % 10 == 0 or self.iteration == total):
                    # Without the bar (logs, batch jobs) a line every 10 iterations shows progress.
                    fields = "  ".join(f"{k} {v}" for k, v in progress_fields(metrics).items())
                    print(f"iter {self.iteration}/{total}  {fields}", flush=True)
                if on_iteration is not None:
                    on_iteration(self.iteration, metrics)
                saved = self.iteration % self.cfg.checkpoint_every == 0 or self.iteration == total
                if saved:
                    self.dist.check_replicas_equal(self._replicated())
                snapshot = self.state_dict() if saved or boundary is not None else None
                boundary = snapshot  # before the write: an interrupt during it saves this iteration
                if saved:
                    self.save(snapshot)
                    if self.cfg.exact_resume:  # a resumed run then starts from exactly this env state
                        self.restart_episodes()
                if self.dist.any(self._stop_requested):
                    if not saved:
                        self.save(snapshot)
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
            kept = f"last good checkpoint: {self.last_path}" if self.last_path.is_file() else "nothing saved"
            self._say(f"\nstopped: {err}; {kept}")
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

    # ------------------------------------------------------------------ state (checkpoints)
    def _parts(self) -> dict[str, nn.Module | torch.optim.Optimizer]:
        """The parts whose state is replicated on every rank, by checkpoint key."""
        return {"actor": self.actor, "critic": self.critic, "actor_norm": self.actor_norm,
                "critic_norm": self.critic_norm, "optimizer": self.optimizer}

    def _rank_state(self) -> dict:
        """This rank's own state, host copies: the random streams, each env layer's state dict and the
        actor's and critic's Gumbel generators."""
        rng = {"torch": torch.get_rng_state(), "minibatch": self.minibatch_rng.get_state()}
        if self.device.type == "cuda":
            rng["torch_cuda"] = torch.cuda.get_rng_state(self.device)
        return _host({"rng": rng, "env": [layer.state_dict() for layer in env_layers(self.env)],
                      "module_extra_state": extra_states(self.actor, self.critic)})

    def state_dict(self) -> dict:
        """Everything a resumed run needs, as host copies: the parts' state dicts, every rank's own state,
        the iteration, the config and beside it the run's resolved env config (the checkpoint's version-3
        layout, :mod:`.checkpoint`, without its format tag).

        Collective in a data-parallel run (rank 0 gathers every rank's state); the other ranks get only
        ``{"iteration": ...}``, since only rank 0 writes.
        """
        rank_states = self.dist.gather_objects(self._rank_state())
        if not self.dist.is_main:
            return {"iteration": self.iteration}
        cfg = self.cfg
        config = cfg.to_dict()
        env_config = config.pop("env")
        return {"encoder": cfg.encoder, "stage": cfg.stage, "iteration": self.iteration,
                "action_dim": int(self.env.action_spec.shape[-1]), "config": config, "env_config": env_config,
                **_host({name: part.state_dict() for name, part in self._parts().items()}),
                "world_size": self.dist.world_size, "rank_states": rank_states}

    def load_state_dict(self, state: dict, mode: str = "resume") -> None:
        """Load a :meth:`state_dict` (or a checkpoint from :func:`~.checkpoint.load_checkpoint`).

        ``mode="resume"`` continues that run: weights, optimiser, lr, random streams, env state, iteration.
        Exact when the run had as many ranks as this one (one, or N under torchrun). A state of N ranks
        loads on M: the replicated state (weights, optimiser, lr, normalisers, iteration) is always exact;
        ranks below min(N, M) continue their own saved random streams, Gumbel draws and terrain levels;
        ranks from N on keep the fresh ones they were built with (seed + rank, initial levels); saved ranks
        from M on are dropped. Every env then starts a fresh episode.

        ``mode="init"`` starts from that run's policy: its actor, critic and normalisers (fresh optimiser,
        iteration 0, the env's own levels and generators).

        Raises:
            ValueError: an unknown ``mode``, a state of another encoder, or env state that does not fit
                this env.
        """
        if mode not in ("resume", "init"):
            raise ValueError(f"mode must be 'resume' or 'init', got {mode!r}")
        if state.get("encoder") != self.cfg.encoder:
            raise ValueError(f"the state holds a {state.get('encoder')!r} policy, this trainer's encoder is "
                             f"{self.cfg.encoder!r}")
        dist = self.dist
        if mode == "init":
            own = None if dist.is_main else extra_states(self.actor, self.critic)
            self._load_weights(state, own)
            self.sync_replicas()
            return
        saved = state["rank_states"]
        mine = saved[dist.rank] if dist.rank < len(saved) else None
        # A rank without saved state keeps its own fresh Gumbel stream rather than rank 0's.
        extra = extra_states(self.actor, self.critic) if mine is None else mine["module_extra_state"]
        self._load_weights(state, extra)
        self.optimizer.load_state_dict(state["optimizer"])
        if dist.is_main and len(saved) != dist.world_size:
            print(f"resuming a {len(saved)}-rank checkpoint on {dist.world_size} rank(s): weights, optimiser "
                  "and normalisers are exact; per-rank random streams and terrain levels are kept for "
                  f"ranks < {min(len(saved), dist.world_size)} only", flush=True)
        if mine is not None:
            self._load_rank_state(mine)
        self.iteration = int(state["iteration"])
        self.sync_replicas()
        self.restart_episodes()

    def _load_weights(self, state: dict, extra: dict | None) -> None:
        """Actor, critic and normaliser weights of ``state``; ``extra`` (:func:`~.checkpoint.extra_states`)
        replaces its (rank 0's) Gumbel generator states, so a rank other than 0 keeps its own stream."""
        sds = {"actor": dict(state["actor"]), "critic": dict(state["critic"])}
        for key, value in (extra or {}).items():
            prefix, k = key.split(".", 1)
            sds[prefix][k] = value
        self.actor.load_state_dict(sds["actor"])
        self.critic.load_state_dict(sds["critic"])
        self.actor_norm.load_state_dict(state["actor_norm"])
        self.critic_norm.load_state_dict(state["critic_norm"])

    def _load_rank_state(self, mine: dict) -> None:
        rng = mine["rng"]
        torch.set_rng_state(rng["torch"])
        if "torch_cuda" in rng and self.device.type == "cuda":
            torch.cuda.set_rng_state(rng["torch_cuda"], self.device)
        self.minibatch_rng.set_state(rng["minibatch"])
        layers = env_layers(self.env)
        names = [type(layer).__name__ for layer in layers]
        if len(mine["env"]) != len(layers):
            raise ValueError(f"the state holds {len(mine['env'])} env layer(s), this env has {len(layers)} "
                             f"({', '.join(names)})")
        for layer, name, sd in zip(layers, names, mine["env"], strict=True):
            try:
                layer.load_state_dict(sd)
            except (RuntimeError, ValueError) as err:
                raise ValueError(f"the state does not fit this env's {name}: {err}") from None

    # ------------------------------------------------------------------ checkpoint files (.checkpoint)
    @property
    def last_path(self) -> Path:
        return last_checkpoint_path(self.out)

    def save(self, snapshot: dict | None = None) -> Path | None:
        """Write ``snapshot`` (default: :meth:`state_dict` now) as ``iter_XXXXXX.pt`` and ``last.pt`` under
        ``<out>/checkpoints`` and prune the iteration checkpoints ``cfg.keep_last`` / ``cfg.keep_every`` do
        not keep. Rank 0 writes; the others return None."""
        snapshot = self.state_dict() if snapshot is None else snapshot
        if not self.dist.is_main:
            return None
        return write_run_checkpoint(snapshot, self.out, self.cfg.keep_last, self.cfg.keep_every)

    def resume(self, path: str | Path) -> None:
        """Continue the run saved at ``path``: :meth:`load_state_dict` of its checkpoint, mode resume."""
        self._load_file(path, "resume")

    def init_from(self, path: str | Path) -> None:
        """Start from another run's policy: :meth:`load_state_dict` of its checkpoint, mode init."""
        self._load_file(path, "init")

    def _load_file(self, path: str | Path, mode: str) -> None:
        state = load_checkpoint(path, encoder=self.cfg.encoder)
        try:
            self.load_state_dict(state, mode=mode)
        except ValueError as err:
            raise ValueError(f"checkpoint {str(path)!r}: {err}") from None


def progress_fields(metrics: dict[str, float], short: bool = False) -> dict[str, str]:
    """The metrics a progress line shows, formatted (``short``: the progress bar's names). The episode
    return and length read ``n/a`` until an episode has finished (they are NaN in the metrics then)."""
    def num(name: str, digits: int) -> str:
        value = metrics[name]
        return f"{value:.{digits}f}" if math.isfinite(value) else "n/a"

    if short:
        return {"ret": num("episode_return", 2), "lvl": num("terrain_level", 2),
                "sps": num("env_steps_per_s", 0), "kl": num("kl", 4)}
    return {"return": num("episode_return", 3), "ep_len": num("episode_length", 1),
            "level": num("terrain_level", 2), "steps/s": num("env_steps_per_s", 0), "kl": num("kl", 4)}


def env_layers(env: EnvBase) -> list[nn.Module]:
    """The env's modules that hold run state, outermost first: the transform of each ``TransformedEnv``
    layer (torchrl's ``TransformedEnv.state_dict`` is its transform's alone), then the base env."""
    layers = []
    while isinstance(env, TransformedEnv):
        layers.append(env.transform)
        env = env.base_env
    return [*layers, env]


def _host(tree):
    """``tree`` (nested dicts / lists / tuples) with every tensor detached and cloned into host memory."""
    if torch.is_tensor(tree):
        return tree.detach().cpu().clone()
    if isinstance(tree, dict):
        return {k: _host(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(_host(v) for v in tree)
    return tree
