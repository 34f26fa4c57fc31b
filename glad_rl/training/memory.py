"""Host memory of a CPU training run, estimated before anything is built, and what this machine has.

The model is fitted to peak resident sizes of the CPU backend on flat ground (docs/BENCHMARKS.md). The
peak is GAE's critic pass over the whole rollout, so it grows with num_envs x steps_per_env and not with
the minibatch size or the encoder.
"""

from __future__ import annotations

GIB = 2**30
MEMORY_BASE_BYTES = 0.8 * GIB  # Python, torch, MuJoCo, the networks
MEMORY_PER_ENV_BYTES = 0.95 * 2**20  # each env's physics and observation buffers
MEMORY_PER_SAMPLE_BYTES = 360 * 2**10  # each stored env step, and GAE's pass over it


def memory_estimate_bytes(num_envs: int, steps_per_env: int) -> float:
    """Estimated peak host memory of a CPU run of ``num_envs`` envs and ``steps_per_env`` steps each."""
    per_env = MEMORY_PER_ENV_BYTES + steps_per_env * MEMORY_PER_SAMPLE_BYTES
    return MEMORY_BASE_BYTES + num_envs * per_env


def available_memory_bytes() -> int | None:
    """``MemAvailable`` of ``/proc/meminfo`` (Linux), None where it cannot be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None  # not Linux, or an unreadable /proc/meminfo
    return None


def check_memory(num_envs: int, steps_per_env: int, available: int | None) -> None:
    """ValueError naming ``--num-envs`` when the run's estimated peak (:func:`memory_estimate_bytes`)
    exceeds ``available`` bytes of host memory (None: unknown, not checked)."""
    if available is None:
        return
    need = memory_estimate_bytes(num_envs, steps_per_env)
    if need <= available:
        return
    per_env = memory_estimate_bytes(1, steps_per_env) - MEMORY_BASE_BYTES
    fits = max(0, int((available - MEMORY_BASE_BYTES) // per_env))
    raise ValueError(f"--num-envs {num_envs} needs about {need / GIB:.1f} GiB of memory at --steps-per-env "
                     f"{steps_per_env} (an estimate), but {available / GIB:.1f} GiB is available here; "
                     f"about {fits} envs fit")
