"""Per-iteration training statistics from a rollout, computed on device with few host syncs."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from glad_rl.envs.observations import critic_base_velocities
from glad_rl.training.distributed import Distributed


class EpisodeTracker:
    """Running return / length per env across rollouts, for the statistics of finished episodes."""

    def __init__(self, num_envs: int, device: torch.device):
        self.ret = torch.zeros(num_envs, device=device)
        self.length = torch.zeros(num_envs, device=device)

    def reset(self) -> None:
        self.ret.zero_()
        self.length.zero_()


def tracking_errors(nxt: TensorDictBase, critic_proprio_key: str = "critic_proprio",
                    command_key: str = "command") -> dict[str, torch.Tensor]:
    """Mean velocity-tracking errors of a rollout's next-step entries (any batch shape), or {} when the
    keys are absent: ``lin_vel_error`` m/s from the critic proprio's base linear velocity and
    ``yaw_rate_error`` rad/s from its noiseless base angular velocity (``critic_base_velocities``), against
    the commands (vx, vy, yaw rate) of the same steps."""
    proprio, command = nxt.get(critic_proprio_key, None), nxt.get(command_key, None)
    if proprio is None or command is None:
        return {}
    lin_vel, ang_vel = critic_base_velocities(proprio)
    lin = (lin_vel[..., 0:2] - command[..., 0:2]).norm(dim=-1).mean()
    yaw = (ang_vel[..., 2] - command[..., 2]).abs().mean()
    return {"lin_vel_error": lin, "yaw_rate_error": yaw}


def rollout_metrics(batch: TensorDictBase, episodes: EpisodeTracker, dist: Distributed | None = None,
                    counts: dict[str, torch.Tensor] | None = None) -> dict[str, float]:
    """Statistics of one rollout ``batch`` (N, T); advances ``episodes`` across it.

    Returns (plain floats): ``episode_return`` / ``episode_length`` (mean over episodes that finished in this
    rollout, NaN if none did), ``fall_rate`` (finished episodes that ended in a fall), ``reward_per_step``,
    ``reward_terms/<name>`` (mean per step), ``terrain_level`` (mean), ``base_height`` (mean pelvis height
    above the terrain, m, when the env reports it), ``nan_resets`` (count), ``episodes_finished``,
    ``obs_abs_max`` (for the NaN guard; NaN reads as inf), ``command_vx_max`` (the top of the vx range, when
    the env reports it), each entry of ``counts`` (scalar tensors, summed) and, when the batch holds the
    critic's base velocities and the commands, the tracking errors ``lin_vel_error`` (mean
    ``|v_xy - cmd_xy|``, m/s, base frame) and ``yaw_rate_error`` (mean ``|w_z - cmd_yaw|``, rad/s).

    With ``dist`` (a data-parallel run, every rank with the same N and T) every statistic is over all
    ranks' envs: sums and counts are summed, per-step means averaged, ``obs_abs_max`` the maximum.
    """
    dist = Distributed() if dist is None else dist
    nxt = batch.get("next")
    reward = nxt.get("reward").squeeze(-1)  # (N, T)
    done = nxt.get("done").squeeze(-1)
    fell = nxt.get("fell", None)
    fell = torch.zeros_like(done) if fell is None else fell.squeeze(-1)
    ret_sum = torch.zeros((), device=reward.device)
    len_sum = torch.zeros((), device=reward.device)
    n_done = torch.zeros((), device=reward.device)
    n_fell = torch.zeros((), device=reward.device)
    for t in range(reward.shape[1]):
        episodes.ret += reward[:, t]
        episodes.length += 1
        d = done[:, t]
        ret_sum += (episodes.ret * d).sum()
        len_sum += (episodes.length * d).sum()
        n_done += d.sum()
        n_fell += (fell[:, t] & d).sum()
        episodes.ret.masked_fill_(d, 0.0)
        episodes.length.masked_fill_(d, 0.0)
    sums = {"ret_sum": ret_sum, "len_sum": len_sum, "episodes_finished": n_done, "n_fell": n_fell,
            **(counts or {})}
    means = {"reward_per_step": reward.mean()}
    terms = nxt.get("reward_terms", None)
    if terms is not None:
        for name, value in terms.items():
            means[f"reward_terms/{name}"] = value.float().mean()
    for key, name in (("terrain_level", "terrain_level"), ("command_vx_max", "command_vx_max"),
                      ("base_height", "base_height"), ("nan_reset", "nan_resets")):
        value = batch.get(key, None)
        if value is None:
            value = nxt.get(key, None)
        if value is not None:
            if name == "nan_resets":
                sums[name] = value.float().sum()
            else:
                means[name] = value.float().mean()
    if "terrain_level" not in means:
        means["terrain_level"] = torch.zeros((), device=reward.device)
    means.update(tracking_errors(nxt))
    obs = [v for k, v in batch.items(True, True) if v.is_floating_point() and k not in ("advantage",)]
    obs_abs_max = torch.stack([v.abs().max() for v in obs]).max().float().nan_to_num(nan=float("inf"))
    keys = [*sums, *means]
    vec = torch.stack([torch.as_tensor(v, dtype=torch.float32, device=reward.device).reshape(())
                       for v in [*sums.values(), *means.values()]])
    vec = dist.sum_(vec)
    vec[len(sums):] /= dist.world_size
    values = dict(zip(keys, vec.tolist(), strict=True))
    values["obs_abs_max"] = dist.max_(obs_abs_max.reshape(1).to(reward.device)).item()
    ret_sum, len_sum, n_fell = values.pop("ret_sum"), values.pop("len_sum"), values.pop("n_fell")
    n = values["episodes_finished"]
    nan = float("nan")
    ratios = {"episode_return": ret_sum / n if n else nan, "episode_length": len_sum / n if n else nan,
              "fall_rate": n_fell / n if n else nan}
    return {**ratios, **values}
