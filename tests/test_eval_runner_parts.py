import math

import pytest
import torch
from tensordict import TensorDict

from glad_rl.eval.attention_metrics import attention_metrics
from glad_rl.eval.attention_probe import AttentionProbe
from glad_rl.eval.courses import (
    FAILURE_CAUSES,
    EvalConfig,
    _advance,
    _judge,
    default_time_limit,
    foothold_base_xy,
    touchdown_metrics,
)
from glad_rl.training.build import g1_actor_critic


def test_time_limits_and_config_validation():
    assert default_time_limit("a") == 20.0 and default_time_limit("d") == 25.0
    with pytest.raises(ValueError, match="'e'"):
        default_time_limit("e")
    with pytest.raises(ValueError, match="'x'"):
        EvalConfig(courses=("a", "x")).validate()
    with pytest.raises(ValueError, match="hole fraction"):
        EvalConfig(hole_fraction=1.0).validate()


def test_foothold_in_heading_frame():
    base = torch.tensor([[1.0, 2.0, 0.8], [0.0, 0.0, 0.8]])
    feet = torch.tensor([[[1.0, 3.0, 0.0], [2.0, 2.0, 0.1]], [[0.3, 0.4, 0.0], [0.0, 0.0, 0.0]]])
    out = foothold_base_xy(feet, base, torch.tensor([math.pi / 2, 0.0]))
    # heading +y: a foot 1 m along world +y is 1 m ahead; 1 m along world +x is 1 m to the right (-y)
    torch.testing.assert_close(out[0], torch.tensor([[1.0, 0.0], [0.0, -1.0]]), atol=1e-6, rtol=0)
    torch.testing.assert_close(out[1], torch.tensor([[0.3, 0.4], [0.0, 0.0]]))


def test_judge_uses_finish_line_and_first_failure():
    n = 5
    finish = torch.full((n,), 10.0)
    active = torch.ones(n, dtype=torch.bool)
    success = torch.zeros(n, dtype=torch.bool)
    cause = torch.full((n,), -1)
    false = torch.zeros(n, 1, dtype=torch.bool)

    def step(x, fell=None, contact=None, truncated=None):
        return TensorDict({"base_pos_w": torch.tensor([[xi, 0.0, 0.8] for xi in x]),
                           "fell": false if fell is None else torch.tensor(fell)[:, None],
                           "undesired_contact": false if contact is None else torch.tensor(contact)[:, None],
                           "truncated": false if truncated is None else torch.tensor(truncated)[:, None]},
                          [n])

    # robot 0 crosses; robot 1 falls while crossing (fails); robot 2 has a non-foot contact;
    # robot 3 is truncated (episode length) before the line: a failure; robot 4 keeps walking
    _judge(step([10.2, 10.1, 3.0, 4.0, 5.0], fell=[False, True, False, False, False],
                contact=[False, False, True, False, False], truncated=[False, False, False, True, False]),
           finish, active, success, cause)
    assert success.tolist() == [True, False, False, False, False]
    assert active.tolist() == [False, False, False, False, True]
    assert [FAILURE_CAUSES[c] if c >= 0 else None for c in cause.tolist()] == [
        None, "fell", "undesired_contact", "truncated", None]
    # a decided robot stays decided: robot 1 "crossing" again after its reset counts for nothing
    _judge(step([0.0, 11.0, 0.0, 0.0, 9.99]), finish, active, success, cause)
    assert success.tolist() == [True, False, False, False, False] and active[4]
    _judge(step([0.0, 0.0, 0.0, 0.0, 10.0]), finish, active, success, cause)
    assert success.tolist() == [True, False, False, False, True] and not active.any()


def test_progress_is_the_farthest_point_past_the_start_line_of_the_first_attempt():
    start = torch.tensor([2.0, 2.0, 2.0, 5.0])
    active = torch.tensor([True, True, False, True])
    reach = torch.zeros(4)

    def step(x):
        return TensorDict({"base_pos_w": torch.tensor([[xi, 0.0, 0.8] for xi in x])}, [4])

    _advance(step([1.0, 3.5, 9.0, 20.0]), start, active, reach)
    # behind the line: 0; 1.5 m past it; inactive (already decided): unchanged; beyond the course: 10
    assert reach.tolist() == [0.0, 1.5, 0.0, 10.0]
    _advance(step([2.25, 3.0, 9.0, 6.0]), start, active, reach)
    assert reach.tolist() == [0.25, 1.5, 0.0, 10.0]  # the farthest point is kept, not the last


def test_touchdown_metrics_gathers_local_features_per_foot():
    g = torch.Generator().manual_seed(0)
    b, n, k = 4, 187, 32
    cell_xy = torch.randn(b, n, 2, generator=g)
    idx = torch.stack([torch.randperm(n, generator=g)[:k] for _ in range(b)])
    w = torch.softmax(torch.randn(b, k, generator=g), -1)
    feet = torch.randn(b, 2, 2, generator=g)
    touchdown = torch.tensor([[True, False], [True, True], [False, False], [False, True]])
    active = torch.tensor([True, True, True, False])
    out = touchdown_metrics({"local_indices": idx, "local_weights": w}, cell_xy, touchdown, feet, active)
    assert out["H"].shape == (3,)  # left of robots 0, 1, right of robot 1 (robot 3 inactive)
    ref = attention_metrics(w[[0, 1, 1]], torch.stack([cell_xy[i, idx[i]] for i in (0, 1, 1)]),
                            feet[[0, 1, 1], [0, 0, 1]])
    for key, val in ref.items():
        torch.testing.assert_close(out[key], val)
    # AME-style: weights over all N features, no gather needed
    full = torch.softmax(torch.randn(b, n, generator=g), -1)
    out = touchdown_metrics({"local_weights": full}, cell_xy, touchdown, feet, active)
    ref = attention_metrics(full[:1], cell_xy[:1], feet[:1, 0])
    torch.testing.assert_close(out["D_attn"][0], ref["D_attn"][0])


@pytest.mark.parametrize("encoder", ["glad", "ame", "glad_no_local"])
def test_probe_finds_the_actor_encoder_and_its_keys(encoder):
    actor, critic = g1_actor_critic(encoder)
    probe = AttentionProbe(actor)
    assert (probe.map_key, probe.proprio_key) == ("height_map", "proprio")
    actor.eval()
    g = torch.Generator().manual_seed(0)
    td = TensorDict({"height_map": torch.randn(3, 33, 21, 3, generator=g),
                     "proprio": torch.randn(3, 96, generator=g)}, [3])
    actor(td)
    att, m = probe(td)
    assert torch.equal(m, td["height_map"])
    # the attention of the actor's own encoder on the inputs the actor read, entry by entry
    enc = actor.module[0][0].module
    assert probe.encoder is enc
    with torch.no_grad():
        _, want = enc(td["height_map"], td["proprio"], return_attention=True)
    assert att.keys() == want.keys() == {"glad": {"global_weights", "local_indices", "local_weights"},
                                         "ame": {"local_indices", "local_weights"},
                                         "glad_no_local": {"global_weights"}}[encoder]
    for key in want:
        torch.testing.assert_close(att[key], want[key], atol=0, rtol=0)
    if encoder == "glad":  # eval mode: the hard top-K of the saliency scores, best first
        scores = enc.saliency(enc.cnn(td["height_map"])).squeeze(-1)
        assert torch.equal(att["local_indices"], scores.topk(enc.k, dim=-1).indices)
    actor.train()
    with pytest.raises(ValueError, match="eval mode"):
        probe(td)
    with pytest.raises(ValueError, match="found 0"):
        AttentionProbe(torch.nn.Linear(2, 2))
