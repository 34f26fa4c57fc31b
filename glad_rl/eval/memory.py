"""Host memory of a test-course evaluation on the CPU, estimated before anything is built.

Fitted to peak resident sizes of one course env (built and reset) on the CPU backend, MuJoCo 4.0.0 with
Menagerie's G1 (docs/BENCHMARKS.md, "Evaluation memory"). The evaluation holds one course env at a time.
What dominates is the stage-2 randomisation of friction and torso mass: on the CPU backend it gives every
robot its own copy of the MuJoCo model, height field included.
"""

from __future__ import annotations

from glad_rl.envs.terrain.courses import course_grid_shape
from glad_rl.training.memory import GIB

MIB = 2**20
EVAL_BASE_BYTES = 0.8 * GIB  # Python, torch, MuJoCo, the policies
BYTES_PER_CELL = 40  # each cell of the course grid, in NumPy, torch and MuJoCo
BYTES_PER_ROBOT = 1 * MIB  # each robot's physics state and observation buffers
MODEL_BYTES = 73 * MIB  # one copy of the MuJoCo model without its height field


def model_copy_bytes(instances: int) -> float:
    """One robot's own copy of the MuJoCo model of ``instances`` course instances (float32 heights)."""
    nx, ny = course_grid_shape(instances)
    return MODEL_BYTES + 4 * nx * ny


def eval_memory_bytes(robots: int, instances: int, model_per_robot: bool) -> float:
    """Estimated peak host memory of evaluating ``robots`` robots on ``instances`` course instances;
    ``model_per_robot``: each robot has its own model copy (stage 2 on the CPU backend)."""
    nx, ny = course_grid_shape(instances)
    per_robot = BYTES_PER_ROBOT + (model_copy_bytes(instances) if model_per_robot else 0)
    return EVAL_BASE_BYTES + BYTES_PER_CELL * nx * ny + robots * per_robot


def check_eval_memory(robots: int, instances: int, env_stage: int, backend: str,
                      available: int | None) -> None:
    """ValueError naming ``--robots`` when the estimate (:func:`eval_memory_bytes`) exceeds ``available``
    bytes (None: unknown, not checked), with how many robots fit."""
    if available is None:
        return
    copies = backend == "cpu" and env_stage == 2
    need = eval_memory_bytes(robots, instances, copies)
    if need <= available:
        return
    per_robot = eval_memory_bytes(1, instances, copies) - eval_memory_bytes(0, instances, copies)
    fits = max(0, int((available - eval_memory_bytes(0, instances, copies)) // per_robot))
    why = (f" (at --env-stage 2 each robot gets its own {model_copy_bytes(instances) / MIB:.0f} MiB copy of "
           "the MuJoCo model, for its friction and mass; --env-stage 1 has none)" if copies else "")
    raise ValueError(f"--robots {robots} with --instances {instances} needs about {need / GIB:.1f} GiB of "
                     f"memory on the {backend} backend (an estimate){why}, but {available / GIB:.1f} GiB is "
                     f"available here; about {fits} robots fit")
