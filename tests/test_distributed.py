"""Data-parallel PPO on the CPU with gloo: two ranks spawned with torch.multiprocessing, and torchrun.

Each spawned rank joins through :func:`glad_rl.training.init_distributed` (torchrun's env:// variables
set by hand), writes what it saw to a file, and the assertions run here in the test process.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from tensordict import TensorDict
from torch import nn

from glad_rl.envs.config import MapConfig, make_config
from glad_rl.envs.curriculum import TerrainCurriculum
from glad_rl.modules import update_batchnorm_stats
from glad_rl.modules.feature_cnn import FeatureCNN
from glad_rl.training import (
    Distributed,
    PPOConfig,
    RunningObsNorm,
    build_trainer,
    init_distributed,
    load_checkpoint,
    small_demo_config,
)
from glad_rl.training.metrics import EpisodeTracker, rollout_metrics

pytestmark = pytest.mark.usefixtures("one_torch_thread")

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_glad.py"
E, T = 6, 5  # envs per rank, steps per env of the synthetic statistics
TIMING = ("collect_time_s", "update_time_s", "iteration_time_s", "env_steps_per_s")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def join(rank: int, world: int, port: int) -> Distributed:
    """What torchrun does for a worker: the env:// variables, then our init."""
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    return init_distributed("cpu")


def spawn(worker, *args) -> None:
    mp.spawn(worker, args=(2, free_port(), *args), nprocs=2, join=True)


def tiny_cfg(out, **kw):
    base = dict(num_envs=2, iterations=2, checkpoint_every=2, env=make_config(1, nthread=1),
                ppo=PPOConfig(steps_per_env=4, epochs=2, minibatches=2))
    return small_demo_config(out=str(out), **{**base, **kw})


def policy_state(trainer) -> dict:
    """Every replicated tensor (weights and buffers) plus the learning rate."""
    out = {f"{name}.{k}": v.detach().clone() for name in ("actor", "critic", "actor_norm", "critic_norm")
           for k, v in getattr(trainer, name).state_dict().items() if torch.is_tensor(v)}
    out["lr"] = torch.tensor(trainer.optimizer.param_groups[0]["lr"])
    return out


def env_state(rank_state: dict) -> dict:
    """The (flat-ground, untransformed) env's saved extra state: its generator and terrain levels."""
    (layer,) = rank_state["env"]
    return layer["_extra_state"]


def assert_same(a: dict, b: dict, what: str) -> None:
    assert a.keys() == b.keys(), what
    for k in a:
        assert torch.equal(a[k], b[k]), (what, k)


def same_metrics(a: list[dict], b: list[dict]) -> bool:
    """Per-iteration metrics equal (NaN == NaN), timings left out."""
    return len(a) == len(b) and all(
        x.keys() == y.keys() and all(k in TIMING or x[k] == y[k] or (math.isnan(x[k]) and math.isnan(y[k]))
                                     for k in x) for x, y in zip(a, b, strict=True))


# ---------------------------------------------------------------------------------------- statistics
def synthetic(world: int = 2) -> dict:
    """world x E envs of data; rank r takes rows [r E, (r + 1) E)."""
    g = torch.Generator().manual_seed(0)
    n = world * E
    done = torch.rand(n, T, 1, generator=g) < 0.3
    return {
        "obs": [torch.randn(n, T, 7, generator=g) * 3 + 1, torch.randn(n, T, 7, generator=g) - 2],
        "adv": torch.randn(n, T, generator=g) * 2 + 0.5,
        "maps": torch.randn(n, 33, 21, 3, generator=g),
        "x": torch.randn(n, 5, generator=g),
        "levels": torch.randint(0, 10, (n,), generator=g),
        "distance": torch.rand(n, generator=g) * 8,
        "commanded": torch.rand(n, generator=g) * 8,
        "reset": torch.rand(n, generator=g) < 0.7,
        "rollout": TensorDict({
            "proprio": torch.randn(n, T, 4, generator=g),
            "terrain_level": torch.randint(0, 10, (n, T), generator=g),
            "next": TensorDict({"reward": torch.randn(n, T, 1, generator=g), "done": done,
                                "fell": done & (torch.rand(n, T, 1, generator=g) < 0.5)}, [n, T]),
        }, [n, T]),
    }


def statistics(data: dict, rows: slice, dist: Distributed, count: float) -> dict:
    """Every reduced statistic, from ``data[rows]`` on this rank."""
    out = {}
    norm = RunningObsNorm(["obs"], ["obs_n"], [(7,)])
    for obs in data["obs"]:
        local = TensorDict({"obs": obs[rows]}, [obs[rows].shape[0], T])
        norm.update(local, dist.sum_ if dist.active else None)
    out["norm"] = {k: v.clone() for k, v in norm.state_dict().items()}
    out["adv"] = torch.stack(dist.mean_std(data["adv"][rows]))
    with torch.random.fork_rng():
        torch.manual_seed(0)  # the same weights in every process
        cnn, lin = FeatureCNN(MapConfig()), nn.Linear(5, 3)
    with dist.global_batch_norm(cnn):
        update_batchnorm_stats(cnn, data["maps"][rows], max_samples=None)
    out["bn"] = {k: v.clone() for k, v in cnn.state_dict().items()}
    lin(data["x"][rows]).pow(2).mean().backward()
    dist.average_gradients_(lin.parameters())
    out["grad"] = lin.weight.grad.clone()
    cur = TerrainCurriculum(num_levels=10, tile_size=8.0, seed=dist.rank)
    cur._last = {"terrain_level": data["levels"][rows], "episode_distance": data["distance"][rows],
                 "commanded_distance": data["commanded"][rows]}
    reset = data["reset"][rows, None]
    cur._reset_env_preprocess(TensorDict({"_reset": reset}, [reset.shape[0]]))
    out["moves"] = dist.sum_(cur.pop_move_counts())
    out["moves_after_pop"] = cur.pop_move_counts()
    batch = data["rollout"][rows]
    out["metrics"] = rollout_metrics(batch, EpisodeTracker(batch.shape[0], torch.device("cpu")), dist,
                                     {"counted": torch.tensor(count)})
    return out


def stats_worker(rank: int, world: int, port: int, out: Path) -> None:
    dist = join(rank, world, port)
    res = statistics(synthetic(world), slice(rank * E, (rank + 1) * E), dist, count=rank + 1.0)
    res["any_rank1"] = dist.any(rank == 1)
    res["any_none"] = dist.any(False)
    dist.check_replicas_equal({"same": torch.ones(3)})
    try:
        dist.check_replicas_equal({"rank": torch.tensor([float(rank)])})
    except RuntimeError as err:
        res["diverged"] = str(err)
    torch.save(res, out / f"stats{rank}.pt")
    dist.close()


def test_two_ranks_statistics_equal_one_rank_with_all_envs(tmp_path):
    spawn(stats_worker, tmp_path)
    ranks = [torch.load(tmp_path / f"stats{r}.pt", weights_only=False) for r in range(2)]
    ref = statistics(synthetic(), slice(None), Distributed(), count=3.0)  # 1 rank x 2E envs
    for res in ranks:
        for k in ("mean", "var", "count"):
            key = f"stats.0.{k}"
            torch.testing.assert_close(res["norm"][key], ref["norm"][key], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(res["adv"], ref["adv"], rtol=1e-5, atol=1e-6)
        for k, v in ref["bn"].items():  # bn2's input was normalised with the pooled bn1 statistics
            torch.testing.assert_close(res["bn"][k], v, rtol=1e-4, atol=1e-5, msg=k)
        torch.testing.assert_close(res["grad"], ref["grad"], rtol=1e-5, atol=1e-6)
        assert torch.equal(res["moves"], ref["moves"]) and ref["moves"].sum() > 0
        assert torch.equal(res["moves_after_pop"], torch.zeros(2, dtype=torch.long))
        assert res["metrics"].keys() == ref["metrics"].keys()
        for k, v in ref["metrics"].items():
            assert res["metrics"][k] == pytest.approx(v, rel=1e-5, abs=1e-6), k
        assert ref["metrics"]["episodes_finished"] > 0 and ref["metrics"]["counted"] == 3.0
        assert res["any_rank1"] and not res["any_none"]
        assert "diverged from rank 0" in res["diverged"]
    assert "differing here: ['rank']" in ranks[1]["diverged"]
    # the statistics are the pooled ones, not rank 0's own half
    own = statistics(synthetic(), slice(0, E), Distributed(), count=1.0)
    assert not torch.allclose(own["norm"]["stats.0.mean"], ref["norm"]["stats.0.mean"])


def test_init_distributed_needs_torchrun_environment(monkeypatch):
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(k, raising=False)
    with pytest.raises(RuntimeError, match="missing RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR, MASTER_PORT"):
        init_distributed("cpu")
    with pytest.raises(ValueError, match="'cuda:1'.*cuda:LOCAL_RANK"):
        Distributed(rank=1, world_size=2, local_rank=1, backend="nccl").device_for("cuda:1")
    assert Distributed(rank=1, world_size=2, local_rank=1).device_for("cuda") == torch.device("cuda", 1)
    assert Distributed().device_for("cuda:1") == torch.device("cuda", 1)


# ---------------------------------------------------------------------------------------- training
def train_worker(rank: int, world: int, port: int, tmp: Path) -> None:
    dist = join(rank, world, port)
    res = {}

    def run(name, trainer, hook=None):
        log = []

        def on_iteration(i, m):
            log.append(m)
            if hook is not None:
                hook(i, m)

        res[f"{name}_status"] = trainer.train(progress=False, on_iteration=on_iteration)
        res[f"{name}_metrics"], res[f"{name}_final"] = log, policy_state(trainer)
        res[f"{name}_iteration"] = trainer.iteration

    # a: two iterations, a checkpoint after each
    a = build_trainer(tiny_cfg(tmp / "a", checkpoint_every=1, exact_resume=True), dist=dist)
    res["a_initial"] = policy_state(a)
    run("a", a)
    # b: resume a's first checkpoint on as many ranks: must redo iteration 2 exactly
    b = build_trainer(tiny_cfg(tmp / "b", exact_resume=True), dist=dist)
    b.resume(str(tmp / "a" / "checkpoints" / "iter_000001.pt"))
    run("b", b)
    # c: only rank 1 asks to stop (a signal on one rank): both stop after that iteration, with a checkpoint
    c = build_trainer(tiny_cfg(tmp / "c", iterations=3, checkpoint_every=10), dist=dist)
    run("c", c, hook=lambda i, m: c.request_stop() if (i == 1 and rank == 1) else None)
    # d: only rank 1's critic turns NaN: both stop without writing
    d = build_trainer(tiny_cfg(tmp / "d", iterations=3, checkpoint_every=10), dist=dist)

    def poison(i, m):
        if i == 1 and rank == 1:
            with torch.no_grad():
                d.critic.module.mlp[-1].bias.fill_(float("nan"))

    run("d", d, hook=poison)
    # e: a one-rank checkpoint resumed on two ranks
    e = build_trainer(tiny_cfg(tmp / "e"), dist=dist)
    e.resume(str(tmp / "one_rank" / "checkpoints" / "last.pt"))
    res["e_resumed"] = policy_state(e)
    run("e", e)
    torch.save(res, tmp / f"train{rank}.pt")
    dist.close()


@pytest.fixture(scope="module")
def two_rank_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dist")
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    one = build_trainer(tiny_cfg(tmp / "one_rank", iterations=1, checkpoint_every=1))
    one.train(progress=False)
    torch.set_num_threads(n)
    spawn(train_worker, tmp)
    return tmp, [torch.load(tmp / f"train{r}.pt", weights_only=False) for r in range(2)]


@pytest.mark.slow
def test_two_ranks_train_to_identical_parameters(two_rank_runs):
    tmp, (r0, r1) = two_rank_runs
    # rank 1 built its modules from seed + 1: identical only because rank 0's were broadcast
    assert_same(r0["a_initial"], r1["a_initial"], "initial")
    assert r0["a_status"] == r1["a_status"] == "done"
    assert_same(r0["a_final"], r1["a_final"], "after 2 iterations")
    assert any(not torch.equal(r0["a_initial"][k], r0["a_final"][k]) for k in r0["a_final"])
    assert same_metrics(r0["a_metrics"], r1["a_metrics"])  # logged statistics are the global ones
    ckpt = load_checkpoint(tmp / "a" / "checkpoints" / "last.pt")
    assert ckpt["iteration"] == 2 and ckpt["world_size"] == 2 and len(ckpt["rank_states"]) == 2
    for k in ckpt["actor"]:
        if torch.is_tensor(ckpt["actor"][k]):
            assert torch.equal(ckpt["actor"][k], r0["a_final"][f"actor.{k}"]), k
    # the ranks ran distinct envs: their env generators and minibatch draws differ
    s0, s1 = ckpt["rank_states"]
    assert not torch.equal(env_state(s0)["generator"], env_state(s1)["generator"])
    assert not torch.equal(s0["rng"]["minibatch"], s1["rng"]["minibatch"])
    # only rank 0 logs: the header row and one line per iteration, not one per rank
    assert len((tmp / "a" / "logs" / "scalars" / "reward_per_step.csv").read_text().splitlines()) == 3


@pytest.mark.slow
def test_two_rank_resume_on_two_ranks_is_exact(two_rank_runs):
    _, (r0, r1) = two_rank_runs
    for r in (r0, r1):
        assert r["b_status"] == "done"
        assert_same(r["b_final"], r["a_final"], "resumed vs uninterrupted")
        assert same_metrics(r["b_metrics"], r["a_metrics"][1:])


@pytest.mark.slow
def test_stop_and_nan_on_one_rank_stop_every_rank(two_rank_runs):
    tmp, (r0, r1) = two_rank_runs
    assert r0["c_status"] == r1["c_status"] == "interrupted"
    assert r0["c_iteration"] == r1["c_iteration"] == 1
    assert load_checkpoint(tmp / "c" / "checkpoints" / "last.pt")["iteration"] == 1
    assert r0["d_status"] == r1["d_status"] == "nan"
    assert r0["d_iteration"] == r1["d_iteration"] == 1
    assert not (tmp / "d" / "checkpoints").exists()


@pytest.mark.slow
def test_one_rank_checkpoint_resumes_on_two_ranks(two_rank_runs):
    tmp, (r0, r1) = two_rank_runs
    ckpt = load_checkpoint(tmp / "one_rank" / "checkpoints" / "last.pt")
    for r in (r0, r1):
        for k, v in ckpt["actor"].items():
            if torch.is_tensor(v):
                assert torch.equal(r["e_resumed"][f"actor.{k}"], v), k
        assert r["e_status"] == "done" and r["e_iteration"] == 2
    assert_same(r0["e_final"], r1["e_final"], "resumed on two ranks")


@pytest.mark.slow
def test_two_rank_checkpoint_resumes_on_one_rank(two_rank_runs, tmp_path):
    tmp, (r0, _) = two_rank_runs
    path = tmp / "a" / "checkpoints" / "last.pt"
    ckpt = load_checkpoint(path)
    trainer = build_trainer(tiny_cfg(tmp_path, iterations=3))
    trainer.resume(str(path))
    assert trainer.iteration == 2
    assert_same(policy_state(trainer), r0["a_final"], "weights, normalisers and lr")
    assert torch.equal(trainer.minibatch_rng.get_state(), ckpt["rank_states"][0]["rng"]["minibatch"])
    assert torch.equal(trainer.env.levels, env_state(ckpt["rank_states"][0])["levels"])
    assert trainer.train(progress=False) == "done" and trainer.iteration == 3


@pytest.mark.slow
def test_torchrun_launch_stops_on_sigterm_and_resumes_on_one_rank(tmp_path):
    """The recipe under torchrun: SIGTERM (torchrun forwards it) stops both ranks after an iteration,
    rank 0 alone prints and checkpoints, and the 2-rank checkpoint continues in one process."""
    flags = ["--num-envs", "2", "--steps-per-env", "2", "--epochs", "1", "--out", str(tmp_path),
             "--no-progress"]
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2"]
    proc = subprocess.Popen([*torchrun, str(RECIPE), "--distributed", "--iterations", "1000", *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("iter 10/"):
            break
    proc.send_signal(signal.SIGTERM)
    out = "".join(lines) + proc.communicate(timeout=120)[0]
    assert out.count("interrupted: saved the state after iteration") == 1, out  # rank 0 only
    assert out.count("iter 10/1000") == 1, out
    ckpt = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert ckpt["iteration"] >= 10 and ckpt["world_size"] == 2
    last = tmp_path / "checkpoints" / "last.pt"
    resumed = subprocess.run([sys.executable, str(RECIPE), "--resume", str(last),
                              "--iterations", str(ckpt["iteration"] + 1), "--no-progress"],
                             capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "resuming a 2-rank checkpoint on 1 rank(s)" in resumed.stdout
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] == ckpt["iteration"] + 1
