"""Per-iteration training statistics from a rollout, computed on device with one host sync."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase


class EpisodeTracker:
    """Running return / length per env across rollouts, for the statistics of finished episodes."""

    def __init__(self, num_envs: int, device: torch.device):
        self.ret = torch.zeros(num_envs, device=device)
        self.length = torch.zeros(num_envs, device=device)

    def reset(self) -> None:
        self.ret.zero_()
        self.length.zero_()


def rollout_metrics(batch: TensorDictBase, episodes: EpisodeTracker) -> dict[str, float]:
    """Statistics of one rollout ``batch`` (N, T); advances ``episodes`` across it.

    Returns (plain floats): ``episode_return`` / ``episode_length`` (mean over episodes that
    finished in this rollout, NaN if none did), ``fall_rate`` (finished episodes that ended in
    a fall), ``reward_per_step``, ``reward_terms/<name>`` (mean per step), ``terrain_level``
    (mean), ``nan_resets`` (count), ``episodes_finished`` and ``obs_abs_max`` (for the NaN guard).
    """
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
    stats = {"episode_return": ret_sum / n_done, "episode_length": len_sum / n_done,
             "fall_rate": n_fell / n_done, "episodes_finished": n_done, "reward_per_step": reward.mean()}
    terms = nxt.get("reward_terms", None)
    if terms is not None:
        for name, value in terms.items():
            stats[f"reward_terms/{name}"] = value.float().mean()
    for key, name in (("terrain_level", "terrain_level"), ("nan_reset", "nan_resets")):
        value = batch.get(key, None)
        if value is None:
            value = nxt.get(key, None)
        if value is not None:
            stats[name] = value.float().mean() if name == "terrain_level" else value.float().sum()
    if "terrain_level" not in stats:
        stats["terrain_level"] = torch.zeros((), device=reward.device)
    obs = [v for k, v in batch.items(True, True) if v.is_floating_point() and k not in ("advantage",)]
    stats["obs_abs_max"] = torch.stack([v.abs().max() for v in obs]).max()
    keys = list(stats)
    values = torch.stack([torch.as_tensor(stats[k], dtype=torch.float32).reshape(()) for k in keys]).tolist()
    return dict(zip(keys, values, strict=True))
