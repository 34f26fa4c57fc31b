"""Mutation score of the fast tests on the modules whose bugs cost GPU days (mutmut, one worker).

``python benchmarks/mutation_score.py [--rev REV] [--scope NAME ...] [--out FILE.json]`` copies the
repository (the working tree, or the commit ``REV`` via ``git archive``) into a scratch folder per scope,
points mutmut at that scope's module and at the fast test files that exercise it (``-m "not slow"``), runs
``mutmut run --max-children 1`` and prints, per scope, the mutants killed, survived, timed out and
without a covering test, the score ``killed / (mutants - equivalent)`` and the surviving mutants'
names (``mutmut show NAME`` in the scope's folder prints a diff). Mutants judged equivalent (no test can
tell them apart) are listed in :data:`EQUIVALENT` with the reason; docs/BENCHMARKS.md records the runs.

mutmut is a development tool, not a dependency: ``pip install mutmut==3.8.1`` into your venv first. A
slow run (tens of minutes on two cores), kept out of CI.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Scope name -> (module to mutate, the fast test files that exercise it, mutant-name globs (None: all)).
SCOPES: dict[str, tuple[str, tuple[str, ...], tuple[str, ...] | None]] = {
    "encoders": ("glad_rl/modules/encoders.py",
                 ("tests/test_modules.py", "tests/test_encoder_values.py", "tests/test_actor_critic.py"),
                 None),
    "attention": ("glad_rl/modules/attention.py",
                  ("tests/test_modules.py", "tests/test_encoder_values.py"), None),
    "feature_cnn": ("glad_rl/modules/feature_cnn.py",
                    ("tests/test_modules.py", "tests/test_encoder_values.py"), None),
    "rewards": ("glad_rl/envs/rewards.py", ("tests/test_rewards.py", "tests/test_env_outputs.py"), None),
    "observations": ("glad_rl/envs/observations.py", ("tests/test_env_outputs.py", "tests/test_env_g1.py"),
                     None),
    "terminations": ("glad_rl/envs/terminations.py", ("tests/test_terminations.py",), None),
    # The update path only: GAE, advantage normalisation, the minibatch loop, the loss, the clipping.
    "trainer_update": ("glad_rl/training/trainer.py",
                       ("tests/test_trainer_update.py", "tests/test_training.py"),
                       ("glad_rl.training.trainer.xǁPPOTrainerǁupdate__mutmut_*",
                        "glad_rl.training.trainer.xǁPPOTrainerǁcompute_loss__mutmut_*",
                        "glad_rl.training.trainer.xǁPPOTrainerǁ_explained_variance__mutmut_*",
                        "glad_rl.training.trainer.xǁ_ClipPPOLossKLǁ_log_weight__mutmut_*")),
}

_CPU = "a device argument dropped or None: the same tensor on a CPU-only machine (the fast tests' machine)"
_NOOP = "the same computation: .to(None) keeps the dtype, dim=+1 is dim=-1 of a 2-D tensor, einsum labels " \
        "in upper case, an argument set to its default (a float32 tensor of Python floats), or None for False"
_GUARD = "a clamp of U(0, 1) draws that acts only on u = 0 or u > 1 - 1e-7, each drawn with probability 2^-24"
_IMPORT = "runs once at import (ENCODERS), before mutmut switches a mutant on: no test can reach it"

def _m(function: str, *numbers: int) -> list[str]:
    """mutmut's names of the mutants ``numbers`` of ``function`` (``xǁClassǁmethod`` or ``x_function``)."""
    return [f"{function}__mutmut_{n}" for n in numbers]


_TE, _GLAD, _AME, _PPO = "xǁTerrainEncoderǁ", "xǁGLADEncoderǁ", "xǁAMEEncoderǁ", "xǁPPOTrainerǁ"

#: Mutants no test can tell from the original, by scope and mutmut name (after the module's dotted path),
#: with the reason; they are left out of the score.
EQUIVALENT: dict[str, dict[str, str]] = {
    "encoders": {
        **dict.fromkeys([*_m(_TE + "with_proprio_dim", 18, 22), *_m(_TE + "draw_gumbel", 7, 12),
                         *_m(_TE + "set_extra_state", 9), *_m(_GLAD + "encode", 32, 35),
                         *_m(_AME + "_attention_dict", 8, 10)], _CPU),
        **dict.fromkeys([*_m(_TE + "__init__", 18), *_m(_TE + "_unflatten", 5), *_m(_GLAD + "__init__", 24),
                         *_m(_GLAD + "_run", 22, 28, 38, 97, 113, 122), *_m(_GLAD + "encode", 23),
                         *_m(_AME + "_attention_dict", 11), *_m("xǁAMEGCEncoderǁforward", 19, 31, 32)],
                        _NOOP),
        **dict.fromkeys(_m(_GLAD + "encode", 28), "return_attention=True in encode: built, then dropped"),
        **dict.fromkeys(_m(_AME + "__init__", 5, 25, 28), "AME's seed: AME draws no Gumbel noise"),
        **dict.fromkeys(_m(_TE + "__init__", 2), "the base class's default seed: each subclass passes one"),
        **dict.fromkeys(_m(_AME + "_local_features", 8), "points.to(None): float32 already; cat promotes"),
        **dict.fromkeys(_m("x__constructor", *range(1, 7)), _IMPORT),
    },
    "attention": {
        **dict.fromkeys([*_m("xǁOneQueryAttentionǁforward", 31, 47, 49, 64, 74),
                         *_m("x_straight_through_topk", 7, 13, 14, 15, 30, 32, 38)], _NOOP),
        **dict.fromkeys(_m("x_sample_gumbel", 4, 7), _CPU),
        **dict.fromkeys(_m("x_sample_gumbel", 8, 14, 15, 16, 17, 18, 19), _GUARD),
    },
    "rewards": {
        **dict.fromkeys([*_m("x__command_speed", 4), *_m("xǁTrackLinVelXYǁ__call__", 7),
                         *_m("xǁAngVelXYǁ__call__", 3), *_m("xǁOrientationǁ__call__", 3),
                         *_m("xǁTorquesǁ__call__", 2), *_m("xǁFeetAirTimeǁ__call__", 4, 12),
                         *_m("xǁTrackLinVelǁ__call__", 7), *_m("xǁTrackAngVelǁ__call__", 8),
                         *_m("xǁUprightǁ__call__", 5), *_m("xǁPostureǁ__call__", 18),
                         *_m("xǁPostureǁbind", 3, 6),
                         *_m("xǁBodyAngVelǁ__call__", 3), *_m("xǁAngularMomentumǁ__call__", 2),
                         *_m("xǁJointLimitsǁ__call__", 3, 22), *_m("xǁActionRateǁ__call__", 3),
                         *_m("xǁFeetSlipǁ__call__", 8), *_m("xǁFootClearanceǁ__call__", 10),
                         *_m("xǁFootSwingHeightǁ__call__", 7), *_m("xǁSoftLandingǁ__call__", 7)], _NOOP),
        **dict.fromkeys([*_m("xǁPostureǁbind", 4, 7), *_m("xǁRewardFunctionǁ__init__", 7),
                         *_m("x_compute_reward_terms", 5, 8)], _CPU),
    },
    "observations": dict.fromkeys(_m("x_gravity_in_base", 4, 7), _CPU),
    "trainer_update": {
        **dict.fromkeys(_m(_PPO + "update", 43, 46), _CPU),
        **dict.fromkeys(_m(_PPO + "update", 78, 155, 158, 160), _NOOP + "; zip's strict on equal lengths"),
        **dict.fromkeys(_m(_PPO + "update", 19), "std - 1e-8 for std + 1e-8: below float32 resolution at an "
                                                  "advantage std near 1, and 0 / x is 0 at no spread"),
        **dict.fromkeys(_m(_PPO + "update", 96, 97), "zero_grad(set_to_none=False): every parameter gets a "
                                                      "gradient in every step, so Adam steps alike"),
        **dict.fromkeys(_m("xǁ_ClipPPOLossKLǁ_log_weight", 3), "torchrl reads adv_shape only for composite "
                                                                 "(tensordict) log-probabilities"),
    },
    "feature_cnn": {
        **dict.fromkeys(_m("xǁFeatureCNNǁ__init__", 57, 68, 69, 97, 100, 107, 113), _NOOP),
        **dict.fromkeys(_m("xǁFeatureCNNǁforward", 20), "x[..., 2:4] of a 3-channel map is x[..., 2:3]"),
    },
}

_KILLED = {"killed", "timeout", "segfault"}


def _copy_tree(dest: Path, rev: str | None) -> None:
    """The repository's files at ``rev`` (None: the working tree's tracked and untracked, not ignored)."""
    if rev is not None:
        data = subprocess.run(["git", "archive", rev], cwd=ROOT, check=True, capture_output=True).stdout
        with tarfile.open(fileobj=BytesIO(data)) as tar:
            tar.extractall(dest, filter="data")
        return
    names = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True,
                           capture_output=True, text=True).stdout.split("\0")
    for name in filter(None, names):
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)


def _configure(dest: Path, module: str, tests: list[str]) -> None:
    """Append mutmut's section to the copy's pyproject.toml: mutate ``module`` only, run ``tests`` only."""
    args = ", ".join(json.dumps(a) for a in [*tests, "-m", "not slow", "-p", "no:cacheprovider"])
    section = ("\n[tool.mutmut]\n"
               'source_paths = ["glad_rl"]\n'
               f'only_mutate = ["{module}"]\n'
               f"pytest_add_cli_args_test_selection = [{args}]\n"
               'pytest_add_cli_args = ["-q", "-x"]\n'
               'also_copy = ["recipes", "checkpoints", "examples", "docs"]\n'  # files tests read or run
               'process_isolation = "forkserver"\n'  # torch is not fork-safe once it ran the stats pass
               "use_git_change_detection = false\n")
    with open(dest / "pyproject.toml", "a") as f:
        f.write(section)


def _statuses(folder: Path) -> dict[str, str]:
    """mutmut name -> status, from ``mutmut results --all true`` (lines ``name: status``)."""
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=folder,
                         capture_output=True, text=True, check=True).stdout
    statuses = {}
    for line in out.splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep and name.startswith("glad_rl."):
            statuses[name] = status.strip()
    return statuses


def _in_scope(statuses: dict[str, str], globs: tuple[str, ...] | None) -> dict[str, str]:
    """The mutants whose names match one of ``globs`` (None: all)."""
    if globs is None:
        return statuses
    return {k: v for k, v in statuses.items() if any(fnmatch.fnmatch(k, g) for g in globs)}


def run_scope(name: str, rev: str | None, workdir: Path, report_only: bool = False,
              rerun_of: Path | None = None) -> dict:
    """Mutate scope ``name`` in ``workdir/name`` and score it. ``rerun_of``: a folder of an earlier run of
    the same module (older tests): only the mutants that survived there run here; the ones it killed keep
    its verdict (for a suite that only gained tests)."""
    module, tests, globs = SCOPES[name]
    folder = workdir / name
    earlier = None if rerun_of is None else _in_scope(_statuses(rerun_of / name), globs)
    names = list(globs or ())
    if earlier is not None:
        names = sorted(k for k, v in earlier.items() if v not in _KILLED)
    if not report_only:
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        _copy_tree(folder, rev)
    present = [t for t in tests if (folder / t).is_file()]
    if not report_only:
        _configure(folder, module, present)
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        with open(folder / "mutmut_run.log", "w") as log:  # mutmut's progress lines
            subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", "1", *names],
                           cwd=folder, env=env, check=False, stdout=log, stderr=subprocess.STDOUT)
    statuses = _statuses(folder)
    if earlier is not None:
        statuses = {k: statuses[k] if k in names else v for k, v in earlier.items()}
    statuses = _in_scope(statuses, globs)
    prefix = module.removesuffix(".py").replace("/", ".") + "."
    listed = {prefix + short for short in EQUIVALENT.get(name, {})}
    # A listed mutant that a test kills was not equivalent after all: it counts as killed, and is reported.
    equivalent = {k for k, v in statuses.items() if k in listed and v not in _KILLED}
    killed = sum(v in _KILLED for v in statuses.values())
    counted = len(statuses) - len(equivalent)
    return {"module": module, "tests": present, "rerun_of": None if rerun_of is None else str(rerun_of),
            "mutants": len(statuses), "equivalent": len(equivalent), "killed": killed,
            "statuses": {s: sum(v == s for v in statuses.values()) for s in sorted(set(statuses.values()))},
            "score": killed / counted if counted else float("nan"),
            "survivors": sorted(k for k, v in statuses.items() if v not in _KILLED and k not in equivalent),
            "listed_but_killed": sorted(k for k, v in statuses.items() if k in listed and v in _KILLED)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rev", default=None, help="measure this commit instead of the working tree")
    parser.add_argument("--scope", action="append", choices=sorted(SCOPES), help="default: every scope")
    parser.add_argument("--out", type=Path, default=None, help="write the results here as JSON")
    parser.add_argument("--workdir", type=Path, default=None, help="scratch folder (default: a new one)")
    parser.add_argument("--report", action="store_true",
                        help="do not run: report the mutants of an earlier run in --workdir")
    parser.add_argument("--rerun-survivors-of", type=Path, default=None, metavar="WORKDIR",
                        help="run only the mutants that survived in this earlier --workdir (same module, "
                             "fewer tests); the ones it killed keep that verdict")
    args = parser.parse_args(argv)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="glad_mutation_"))
    results = {}
    for name in args.scope or list(SCOPES):
        results[name] = run_scope(name, args.rev, workdir, args.report, args.rerun_survivors_of)
        r = results[name]
        print(f"{name}: {r['killed']}/{r['mutants'] - r['equivalent']} killed ({100 * r['score']:.1f} %), "
              f"{r['equivalent']} equivalent; statuses {r['statuses']}", flush=True)
        for survivor in r["survivors"]:
            print(f"  survived: {survivor}")
        for listed in r["listed_but_killed"]:
            print(f"  listed as equivalent but killed: {listed}")
    if args.out is not None:
        args.out.write_text(json.dumps({"rev": args.rev, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
