"""G1 locomotion environment, terrain and physics backends."""
import os

# Keep the 2-core CI machine responsive: torch intra-op threads compete with MuJoCo threads.
os.environ.setdefault("OMP_NUM_THREADS", "2")

from glad_rl.envs.locomotion import G1LocomotionEnv, make_env  # noqa: E402

__all__ = ["G1LocomotionEnv", "make_env"]
