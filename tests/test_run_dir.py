"""A run owns its directory: marked when created, locked while it runs, cleaned of only what it wrote; a
resume never rewinds a run silently."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from glad_rl.training.resume import drop_log_rows_after, rewind_to
from glad_rl.training.run_dir import MARKER, RunDirectory, check_out


def tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def test_a_folder_that_is_not_a_run_is_refused_and_left_alone(tmp_path, monkeypatch, capsys, load_script):
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "important.txt").write_text("mine")
    (tmp_path / "tb").mkdir()
    (tmp_path / "tb" / "events.old").write_text("mine too")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        load_script("recipes/ppo_glad.py").main(["--out", "."])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1
    assert "--out . is a folder that is not a glad_rl run (it holds logs, tb); pass a new or empty" in err
    assert tree(tmp_path) == ["logs", "logs/important.txt", "tb", "tb/events.old"]


def test_new_empty_and_marked_folders_may_be_a_runs_out(tmp_path):
    check_out(tmp_path / "new" / "run")
    check_out(tmp_path)  # empty
    (tmp_path / "logs").mkdir()
    with pytest.raises(ValueError, match="not a glad_rl run"):
        check_out(tmp_path)
    (tmp_path / MARKER).touch()  # a run that was killed before its first checkpoint
    check_out(tmp_path)


def test_a_run_that_saved_nothing_removes_only_what_it_wrote(tmp_path, capsys):
    with RunDirectory(tmp_path / "a" / "b"):
        (tmp_path / "a" / "b" / "logs" / "scalars").mkdir(parents=True)
    assert tree(tmp_path) == []  # the folders it made, its marker and its logs: gone
    with RunDirectory(tmp_path):  # an empty folder that existed: kept, unmarked again
        (tmp_path / "tb").mkdir()
    assert tree(tmp_path) == []
    with RunDirectory(tmp_path):
        (tmp_path / "checkpoints").mkdir()
        (tmp_path / "checkpoints" / "last.pt").write_bytes(b"saved")
    assert tree(tmp_path) == [MARKER, "checkpoints", "checkpoints/last.pt"]  # a run that saved: kept whole
    # A marked run killed before its first checkpoint: the next run clears its logs, and says so.
    run = tmp_path / "killed"
    (run / "logs").mkdir(parents=True)
    (run / MARKER).touch()
    with RunDirectory(run):
        assert tree(run) == [MARKER]
    said = capsys.readouterr().out
    assert "holds no checkpoint: removing the logs an earlier run left there (logs/)" in said


def test_a_locked_run_is_refused_naming_the_process_that_holds_it(tmp_path, monkeypatch, capsys, load_script):
    run = tmp_path / "run"
    with RunDirectory(run):
        holder = rf"--out {run} is in use by another run \(process {os.getpid()}\)"
        with pytest.raises(ValueError, match=holder):
            RunDirectory(run).__enter__()
        monkeypatch.chdir(tmp_path)
        with pytest.raises(SystemExit):
            load_script("recipes/ppo_glad.py").main(["--out", "run"])
        err = capsys.readouterr().err
        assert err == (f"ppo_glad.py: error: --out run is in use by another run (process {os.getpid()}); "
                       "wait for it to end or pass another --out\n")
        assert tree(run) == [MARKER]  # the refused run removed nothing of the holder's
    assert tree(tmp_path) == []  # the holder saved nothing: what it made is gone


def test_the_lock_goes_with_its_process(tmp_path):
    """flock: a process killed outright (SIGKILL) leaves no stale lock behind."""
    code = (f"import sys, time\nsys.path.insert(0, {str(Path(__file__).parents[1])!r})\n"
            "from glad_rl.training.run_dir import RunDirectory\n"
            f"RunDirectory({str(tmp_path)!r}).__enter__()\nprint('locked', flush=True)\ntime.sleep(600)\n")
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "locked\n"
        with pytest.raises(ValueError, match=f"process {holder.pid}"):
            RunDirectory(tmp_path).__enter__()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with RunDirectory(tmp_path):
        assert (tmp_path / MARKER).read_text() == f"glad_rl run directory\npid {os.getpid()}\n"


def fake_run(root: Path, iterations: list[int], last: int) -> Path:
    """A run directory whose checkpoints hold only their iteration, and a CSV row per iteration up to
    ``last``."""
    (root / "checkpoints").mkdir(parents=True)
    for i in iterations:
        torch.save({"iteration": i}, root / "checkpoints" / f"iter_{i:06d}.pt")
    torch.save({"iteration": last}, root / "checkpoints" / "last.pt")
    for name in ("kl.csv", "reward_terms/alive.csv"):
        path = root / "logs" / "scalars" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("iteration,value\n" + "".join(f"{i},0.{i}\n" for i in range(1, last + 1)))
    return root


def test_resuming_an_older_checkpoint_is_refused_naming_both_iterations(tmp_path):
    run = fake_run(tmp_path, [2, 3, 4], last=4)
    old = str(run / "checkpoints" / "iter_000002.pt")
    with pytest.raises(ValueError) as err:
        rewind_to(run, old, 2, allowed=False)
    last = run / "checkpoints" / "last.pt"
    assert str(err.value) == (f"--resume {old} is at iteration 2, but the run in {run} is at iteration 4 "
                              f"({last}); resuming it would rewind the run: pass --rewind to move the later "
                              f"checkpoints aside and drop their log rows, or resume {last}")
    assert (run / "logs" / "scalars" / "kl.csv").read_text().count("\n") == 5  # nothing touched


def test_rewind_moves_later_checkpoints_aside_and_drops_their_log_rows(tmp_path):
    run = fake_run(tmp_path, [2, 3, 4], last=4)
    said = rewind_to(run, str(run / "checkpoints" / "iter_000002.pt"), 2, allowed=True)
    aside = run / "checkpoints" / "rewound_to_000002"
    assert said == (f"moved iter_000003.pt, iter_000004.pt, last.pt to {aside}; dropped 4 log rows past "
                    "iteration 2")
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["iter_000002.pt", "rewound_to_000002"]
    assert torch.load(aside / "last.pt")["iteration"] == 4  # moved, not deleted
    for name in ("kl.csv", "reward_terms/alive.csv"):
        assert (run / "logs" / "scalars" / name).read_text() == "iteration,value\n1,0.1\n2,0.2\n"
    torch.save({"iteration": 3}, run / "checkpoints" / "iter_000003.pt")  # it went on, and is rewound again
    rewind_to(run, str(run / "checkpoints" / "iter_000002.pt"), 2, allowed=True)
    assert (run / "checkpoints" / "rewound_to_000002_2" / "iter_000003.pt").is_file()


def test_resuming_the_newest_checkpoint_drops_the_rows_logged_after_it(tmp_path):
    """A run killed between checkpoints logged iterations its checkpoint does not hold: the resumed run
    logs them again, so each curve stays one line."""
    run = fake_run(tmp_path, [2], last=2)
    (run / "logs" / "scalars" / "kl.csv").write_text("iteration,value\n1,0.1\n2,0.2\n3,0.3\n")
    assert rewind_to(run, str(run / "checkpoints" / "last.pt"), 2, allowed=False) == (
        "dropped 1 log row past iteration 2")
    assert (run / "logs" / "scalars" / "kl.csv").read_text() == "iteration,value\n1,0.1\n2,0.2\n"
    assert rewind_to(run, str(run / "checkpoints" / "last.pt"), 2, allowed=False) is None
    assert drop_log_rows_after(tmp_path / "absent", 0) == 0
