"""rollout_metrics on a hand-made rollout: episode statistics across rollouts, falls, base height."""

import math

import torch
from tensordict import TensorDict

from glad_rl.training.metrics import EpisodeTracker, rollout_metrics


def _rollout(reward, done, fell, base_height):
    n, t = reward.shape
    nxt = TensorDict({"reward": reward[..., None], "done": done[..., None], "fell": fell[..., None],
                      "base_height": base_height}, batch_size=[n, t])
    return TensorDict({"next": nxt}, batch_size=[n, t])


def test_episode_length_fall_rate_and_base_height_by_hand():
    episodes = EpisodeTracker(2, torch.device("cpu"))
    f, t = False, True
    # env 0 ends at step 2 by a fall (return 1 + 2), env 1 at step 3 by the time limit (return 3 * 0.5)
    batch = _rollout(reward=torch.tensor([[1.0, 2.0, 4.0], [0.5, 0.5, 0.5]]),
                     done=torch.tensor([[f, t, f], [f, f, t]]), fell=torch.tensor([[f, t, f], [f, f, f]]),
                     base_height=torch.tensor([[0.7, 0.4, 0.75], [0.76, 0.76, 0.74]]))
    m = rollout_metrics(batch, episodes)
    assert m["episodes_finished"] == 2
    assert math.isclose(m["episode_length"], (2 + 3) / 2)
    assert math.isclose(m["episode_return"], (3.0 + 1.5) / 2, rel_tol=1e-6)
    assert math.isclose(m["fall_rate"], 0.5)
    assert math.isclose(m["reward_per_step"], 8.5 / 6, rel_tol=1e-6)
    assert math.isclose(m["base_height"], (1.85 + 2.26) / 6, rel_tol=1e-6)
    # env 0's new episode (one step, reward 4) carries over: it ends after 2 more steps
    nxt = rollout_metrics(_rollout(reward=torch.tensor([[1.0, 1.0], [0.0, 0.0]]),
                                   done=torch.tensor([[f, t], [f, f]]), fell=torch.tensor([[f, f], [f, f]]),
                                   base_height=torch.full((2, 2), 0.7)), episodes)
    assert nxt["episodes_finished"] == 1
    assert math.isclose(nxt["episode_length"], 3) and math.isclose(nxt["episode_return"], 6.0)
    assert nxt["fall_rate"] == 0.0


def test_no_finished_episode_reads_nan():
    m = rollout_metrics(_rollout(torch.ones(1, 2), torch.zeros(1, 2, dtype=torch.bool),
                                 torch.zeros(1, 2, dtype=torch.bool), torch.ones(1, 2)),
                        EpisodeTracker(1, torch.device("cpu")))
    assert math.isnan(m["episode_length"]) and math.isnan(m["fall_rate"]) and m["episodes_finished"] == 0


def test_tracking_errors_by_hand():
    """Mean |v_xy - cmd_xy| (critic proprio's first three entries: base linear velocity) and mean
    |w_z - cmd_yaw| (its entries 3..5: base angular velocity), over every step."""
    from glad_rl.training.metrics import tracking_errors

    critic = torch.zeros(2, 1, 99)
    critic[0, 0, :6] = torch.tensor([1.0, 0.5, 9.0, 7.0, 7.0, 0.2])  # v_z and w_xy must not count
    critic[1, 0, :6] = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, -1.0])
    command = torch.tensor([[[0.7, 0.1, 0.5]], [[0.0, 0.0, 0.0]]])
    nxt = TensorDict({"critic_proprio": critic, "command": command}, batch_size=[2, 1])
    err = tracking_errors(nxt)
    assert math.isclose(float(err["lin_vel_error"]), (0.5 + 0.0) / 2, rel_tol=1e-6)  # |(0.3, 0.4)| = 0.5
    assert math.isclose(float(err["yaw_rate_error"]), (0.3 + 1.0) / 2, rel_tol=1e-6)
    assert tracking_errors(nxt.exclude("command")) == {}
    m = rollout_metrics(TensorDict({"next": nxt.update({"reward": torch.zeros(2, 1, 1),
                                                        "done": torch.zeros(2, 1, 1, dtype=torch.bool)})},
                                   batch_size=[2, 1]), EpisodeTracker(2, torch.device("cpu")))
    assert math.isclose(m["lin_vel_error"], 0.25, rel_tol=1e-6) and math.isclose(m["yaw_rate_error"], 0.65,
                                                                                    rel_tol=1e-6)
