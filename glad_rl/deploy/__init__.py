"""Deployment: export a trained actor to ONNX (+ JSON sidecar) and run it on a robot at 50 Hz.

- :func:`export_policy` (``recipes/export_policy.py``): checkpoint -> ``policy.onnx`` + ``policy.json``.
- :class:`PolicyRunner`: the on-robot path in one call per control period, joint / IMU readings and a
  map with holes -> PD targets, from the two exported files alone.
- :func:`rehearse`: the runner driving a plain CPU MuJoCo G1 at 50 Hz on flat ground (a rehearsal of
  deployment: readings in, PD targets out, no env).
"""

from glad_rl.deploy.deploy_policy import DeployPolicy, checkpoint_env_config, load_deploy_policy
from glad_rl.deploy.export import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    ExportResult,
    export_onnx,
    export_policy,
    load_sidecar,
    make_session,
    onnx_actions,
    sidecar_path,
    verify_onnx,
)
from glad_rl.deploy.rehearsal import RehearsalResult, rehearse
from glad_rl.deploy.runner import PolicyRunner, RobotState, RunnerStep

__all__ = ["DeployPolicy", "ExportResult", "INPUT_NAMES", "OUTPUT_NAMES", "PolicyRunner", "RehearsalResult",
           "RobotState", "RunnerStep", "checkpoint_env_config", "export_onnx", "export_policy",
           "load_deploy_policy", "load_sidecar", "make_session", "onnx_actions", "rehearse", "sidecar_path",
           "verify_onnx"]
