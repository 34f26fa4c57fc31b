"""Typed configuration of a PPO training run (the recipe exposes every field as a flag).

PPO defaults follow legged_gym / rsl_rl (``rsl_rl/algorithms/ppo.py`` and
``legged_gym/envs/base/legged_robot_config.py::LeggedRobotCfgPPO``), the reference setup for
PPO locomotion on thousands of parallel robots; the run-scale defaults follow the paper
("Training Details": 4096 robots, 10,000 iterations per stage, seed 42).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

# Each name list has one owner, and each owner imports without torch (so does this module, which the
# recipe's --help reads).
from glad_rl.collectors import COLLECTORS
from glad_rl.envs.backends import BACKEND_NAMES
from glad_rl.envs.config import COURSE_NAMES, EnvConfig, env_config_from_dict, make_config
from glad_rl.modules import ENCODER_NAMES

LOGGER_NAMES = ("csv", "tensorboard")


class ConfigError(ValueError):
    """A bad config value, with the fields it is about kept apart from the text.

    ``template`` names the fields as ``{placeholder}`` s and ``fields`` maps each placeholder to
    ``"Owner.field"``, so the one error reads ``TrainConfig.num_envs must be >= 1, got 0`` as a
    ``str`` and ``--num-envs must be >= 1, got 0`` from ``spelled(lambda f: "--" + f.replace("_", "-"))``.
    """

    def __init__(self, template: str, **fields: str):
        self.template, self.fields = template, fields
        super().__init__(template.format(**fields))

    def spelled(self, spell: Callable[[str], str]) -> str:
        """The message with every field written as ``spell(field_name)`` (the name without its owner)."""
        return self.template.format(**{k: spell(v.rsplit(".", 1)[-1]) for k, v in self.fields.items()})


def _text(value) -> str:
    """``repr(value)`` safe inside a :class:`ConfigError` template."""
    return repr(value).replace("{", "{{").replace("}", "}}")


@dataclass
class PPOConfig:
    """PPO hyperparameters (all from rsl_rl's ``PPO`` / legged_gym's ``LeggedRobotCfgPPO``)."""

    steps_per_env: int = 24  # legged_gym num_steps_per_env
    epochs: int = 5  # legged_gym num_learning_epochs
    minibatches: int = 4  # legged_gym num_mini_batches
    clip_epsilon: float = 0.2  # legged_gym clip_param
    gamma: float = 0.99  # legged_gym gamma
    lmbda: float = 0.95  # legged_gym lam
    lr: float = 1e-3  # legged_gym learning_rate (initial value of the adaptive schedule)
    lr_min: float = 1e-5  # rsl_rl adaptive schedule lower bound
    lr_max: float = 1e-2  # rsl_rl adaptive schedule upper bound
    desired_kl: float = 0.01  # legged_gym desired_kl
    adaptive_lr: bool = True  # legged_gym schedule = "adaptive"
    max_grad_norm: float = 1.0  # legged_gym max_grad_norm
    entropy_coeff: float = 0.01  # legged_gym entropy_coef
    value_coeff: float = 1.0  # legged_gym value_loss_coef
    clip_value: bool = True  # legged_gym use_clipped_value_loss
    normalize_advantage: bool = True  # rsl_rl normalises advantages over the whole rollout
    init_action_std: float = 1.0  # rsl_rl init_noise_std: the policy's action std at the start
    collector: str = "torchrl"  # torchrl's Collector, or "lean" (glad_rl.collectors.RolloutCollector)
    # Speed knobs (ours, not rsl_rl's): the terrain encoders compute in bf16 under autocast (MLPs, action
    # distribution and log-probabilities stay float32), and torch.compile of the CNNs, attention blocks
    # and MLPs (glad_rl.modules.compile_networks). Measured in docs/BENCHMARKS.md.
    amp: bool = False
    compile: bool = False

    def validate(self) -> None:
        """Raise a :class:`ConfigError` naming the first bad field."""
        def bad(template: str, *names: str) -> ConfigError:
            return ConfigError(template, **{n: f"PPOConfig.{n}" for n in names})

        for name in ("steps_per_env", "epochs", "minibatches"):
            if getattr(self, name) < 1:
                raise bad(f"{{{name}}} must be >= 1, got {_text(getattr(self, name))}", name)
        for name in ("clip_epsilon", "lr", "lr_min", "lr_max", "desired_kl", "max_grad_norm",
                     "init_action_std"):
            if not getattr(self, name) > 0:
                raise bad(f"{{{name}}} must be > 0, got {_text(getattr(self, name))}", name)
        for name in ("gamma", "lmbda"):
            if not 0 <= getattr(self, name) <= 1:
                raise bad(f"{{{name}}} must be in [0, 1], got {_text(getattr(self, name))}", name)
        if self.collector not in COLLECTORS:
            raise bad(f"{{collector}} must be one of {COLLECTORS}, got {_text(self.collector)}", "collector")
        if self.lr_min > self.lr_max:
            raise bad(f"{{lr_min}} {self.lr_min} is above {{lr_max}} {self.lr_max}", "lr_min", "lr_max")


@dataclass
class TrainConfig:
    """One training run. Defaults are the paper's scale; :func:`small_demo_config` is the CPU demo.

    ``env`` is the run's env config, resolved once (``make_config(stage, preset, **overrides)``) and carried
    whole: the trainer builds the env from it and the checkpoint stores it. The stage is ``env.stage``.
    """

    encoder: str = "glad"
    backend: str = "cpu"
    device: str = "cpu"
    num_envs: int = 4096  # paper, "Training Details"
    terrain: str | None = None  # None: the stage's curriculum layout; "flat" or "a".."d" also accepted
    iterations: int = 10_000  # paper: 10,000 learning iterations per stage
    seed: int = 42  # paper: one fixed seed for all methods
    out: str = "runs/glad"
    checkpoint_every: int = 500
    # Retention of <out>/checkpoints/iter_XXXXXX.pt (last.pt is always kept): the keep_last newest, plus
    # every one whose iteration is a multiple of keep_every (0: none).
    keep_last: int = 5
    keep_every: int = 1000
    # Restart every episode after each checkpoint, so --resume continues bit-exactly (the env's physics
    # state is not in the checkpoint). Off by default: the restarts cap episodes at checkpoint_every x
    # steps_per_env steps and reset all robots at once, which shows in the logged episode lengths; without
    # them a resumed run is exact except that its episodes start fresh.
    exact_resume: bool = False
    # Each episode clock starts at a random step when all envs (re)start, so envs that started together do
    # not time out together (rsl_rl's learn(init_at_random_ep_len=True), as legged_gym's train.py runs it).
    init_at_random_ep_len: bool = True
    logger: str = "csv"
    init_from: str | None = None
    resume: str | None = None
    env: EnvConfig = field(default_factory=make_config)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    @property
    def stage(self) -> int:
        """The training stage (1 or 2): the env's."""
        return self.env.stage

    def validate(self) -> None:
        """Raise a :class:`ConfigError` naming the first bad field (files are not looked at)."""
        def bad(template: str, *names: str) -> ConfigError:
            return ConfigError(template, **{n: f"{'PPOConfig' if n in _PPO_FIELDS else 'TrainConfig'}.{n}"
                                            for n in names})

        self.ppo.validate()
        if not isinstance(self.env, EnvConfig):
            raise bad(f"{{env}} must be an EnvConfig (glad_rl.envs.config.make_config), got "
                      f"{_text(type(self.env).__name__)}", "env")
        for name, valid in (("encoder", ENCODER_NAMES), ("backend", BACKEND_NAMES), ("logger", LOGGER_NAMES),
                            ("stage", (1, 2)), ("terrain", (None, "flat", *COURSE_NAMES))):
            if getattr(self, name) not in valid:
                raise bad(f"{{{name}}} must be one of {valid}, got {_text(getattr(self, name))}", name)
        if not isinstance(self.out, str) or not self.out.strip():
            raise bad(f"{{out}} must name a run directory, got {_text(self.out)}", "out")
        for name in ("num_envs", "iterations", "checkpoint_every", "keep_last"):
            if getattr(self, name) < 1:
                raise bad(f"{{{name}}} must be >= 1, got {_text(getattr(self, name))}", name)
        if self.keep_every < 0:
            raise bad(f"{{keep_every}} must be >= 0 (0: keep no extra checkpoints), got {self.keep_every}",
                      "keep_every")
        samples = self.num_envs * self.ppo.steps_per_env
        if self.ppo.minibatches > samples:
            raise bad(f"{{minibatches}} {self.ppo.minibatches} is more than the {samples} samples of a "
                      f"rollout ({{num_envs}} {self.num_envs} x {{steps_per_env}} {self.ppo.steps_per_env})",
                      "minibatches", "num_envs", "steps_per_env")
        if self.init_from is not None and self.resume is not None:
            raise bad("pass either {init_from} or {resume}, not both", "init_from", "resume")

    def to_dict(self) -> dict:
        """Plain dict (str / int / float / bool / None / tuple / dict) for checkpoints and logs."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """The config :meth:`to_dict` wrote; ValueError naming a field this code does not have."""
        d = dict(d)
        ppo, env = d.pop("ppo", {}), d.pop("env", None)
        for owner, given, fields in (("TrainConfig", d, _TRAIN_FIELDS), ("PPOConfig", ppo, _PPO_FIELDS)):
            unknown = sorted(set(given) - fields)
            if unknown:
                raise ValueError(f"unknown {owner} field {unknown[0]!r}")
        return cls(**d, ppo=PPOConfig(**ppo), env=make_config() if env is None else env_config_from_dict(env))


_PPO_FIELDS = {f.name for f in dataclasses.fields(PPOConfig)}
_TRAIN_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)} - {"ppo", "env"}


def small_demo_config(**overrides) -> TrainConfig:
    """The no-flag default: a few envs and iterations on flat ground, small enough for a laptop's CPU.

    ``overrides`` are :class:`TrainConfig` fields, e.g. ``env=make_config(1, "walk")``; ValueError on any
    other name."""
    unknown = sorted(set(overrides) - _TRAIN_FIELDS - {"ppo", "env"})
    if unknown:
        raise ValueError(f"unknown TrainConfig field {unknown[0]!r} (the env's stage, preset and overrides "
                         "go in env=make_config(stage, preset, **overrides))")
    cfg = TrainConfig(num_envs=4, iterations=5, terrain="flat", out="runs/demo", checkpoint_every=5,
                      ppo=PPOConfig(steps_per_env=24, minibatches=2))
    return dataclasses.replace(cfg, **overrides)
