"""Checkpoint -> ``policy.onnx`` + ``policy.json`` sidecar, checked against PyTorch with onnxruntime.

The ONNX graph is :class:`~glad_rl.deploy.deploy_policy.DeployPolicy` (normaliser folded in, encoder in eval
mode, mean action), exported by ``torch.onnx.export`` (dynamo exporter) with a dynamic batch axis and
every weight inside the one file. The sidecar holds what a robot stack needs around it: the input
layout, joint order, default pose, action scale and clip, PD gains, control rate, map geometry and the
encoder / K used, the env config the policy was trained in, plus the parity measured at export.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from glad_rl.deploy.deploy_policy import DeployPolicy, checkpoint_env_config, load_deploy_policy
from glad_rl.envs.config import EnvConfig, MapConfig
from glad_rl.envs.elevation_map import map_grid_xy_b
from glad_rl.envs.observations import PROPRIO_DIM, PROPRIO_LAYOUT
from glad_rl.envs.robots import g1
from glad_rl.training.checkpoint import check_format_tag

__all__ = ["SIDECAR_FORMAT", "SIDECAR_VERSION", "INPUT_NAMES", "OUTPUT_NAMES", "OPSET", "ExportResult",
           "example_inputs", "export_onnx", "export_policy", "load_sidecar", "make_session", "onnx_actions",
           "policy_metadata", "sidecar_path", "verify_onnx"]

SIDECAR_FORMAT = "glad_rl.deploy_policy"
SIDECAR_VERSION = 2  # 2: with the env config the policy was trained in (``env_config``)
INPUT_NAMES = ("proprio", "height_map")
OUTPUT_NAMES = ("action", "joint_target_offset")
OPSET = 20
PARITY_SAMPLES = 64


@dataclass(frozen=True)
class ExportResult:
    """Where :func:`export_policy` wrote the model and its sidecar, and the sidecar's content."""

    onnx_path: Path
    sidecar_path: Path
    metadata: dict


def sidecar_path(onnx_path: str | os.PathLike) -> Path:
    """``policy.onnx`` -> ``policy.json`` (same folder, same stem)."""
    return Path(onnx_path).with_suffix(".json")


def make_session(onnx_path: str | os.PathLike, threads: int = 1, providers: list[str] | None = None):
    """An ``onnxruntime.InferenceSession`` on ``threads`` intra-op threads (1: one CPU core); ValueError
    naming the file where onnxruntime cannot load it."""
    import onnxruntime as ort
    from onnxruntime.capi.onnxruntime_pybind11_state import Fail, InvalidGraph, InvalidProtobuf, NoSuchFile

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    try:
        return ort.InferenceSession(str(onnx_path), opts, providers=providers or ["CPUExecutionProvider"])
    except (Fail, InvalidGraph, InvalidProtobuf, NoSuchFile) as err:
        why = str(err).splitlines()[0]
        raise ValueError(f"cannot load the ONNX model {str(onnx_path)!r}: {why}") from None


def onnx_actions(session, proprio: np.ndarray, height_map: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run an exported policy: (B, 96), (B, 33, 21, 3) -> ``action``, ``joint_target_offset`` (B, 29)."""
    feeds = {INPUT_NAMES[0]: np.ascontiguousarray(proprio, dtype=np.float32),
             INPUT_NAMES[1]: np.ascontiguousarray(height_map, dtype=np.float32)}
    action, offset = session.run(list(OUTPUT_NAMES), feeds)
    return action, offset


def example_inputs(module: DeployPolicy, map_cfg: MapConfig, batch: int, seed: int = 0
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Random plausible observations: proprio around the normaliser's statistics (B, 96), and a map
    (B, L, W, 3) on the nominal grid with heights 0.755 m +- 0.1 m below the base."""
    gen = torch.Generator().manual_seed(seed)
    stats = module.obs_stats
    proprio = stats.mean + stats.var.sqrt() * torch.randn(batch, PROPRIO_DIM, generator=gen)
    xy = map_grid_xy_b(map_cfg).expand(batch, -1, -1, -1)
    z = -g1.STAND_BASE_HEIGHT + 0.1 * torch.randn(*xy.shape[:-1], 1, generator=gen)
    return proprio, torch.cat((xy, z), dim=-1)


@contextlib.contextmanager
def _quiet_exporter():
    """Silence the exporter's notes that are no problem here (torchvision ops it skips, pytree
    deprecations, the optimiser's constant folding, one shared batch-axis name)."""
    loggers = [logging.getLogger(name) for name in ("torch.onnx", "onnxscript", "onnx_ir")]
    levels = [log.level for log in loggers]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        warnings.filterwarnings("ignore", message=".*axis name.*")
        for log in loggers:
            log.setLevel(logging.ERROR)
        try:
            yield
        finally:
            for log, level in zip(loggers, levels, strict=True):
                log.setLevel(level)


def export_onnx(module: DeployPolicy, path: str | os.PathLike, map_cfg: MapConfig | None = None,
                opset: int = OPSET) -> Path:
    """Write ``module`` as one self-contained ONNX file with a dynamic batch axis named ``"batch"``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module.eval()
    # Batch 2: torch.export specialises a dimension traced at size 1.
    example = example_inputs(module, map_cfg or MapConfig(), batch=2)
    batch = torch.export.Dim("batch")
    with torch.no_grad(), _quiet_exporter():
        torch.onnx.export(module, example, str(path), input_names=list(INPUT_NAMES),
                          output_names=list(OUTPUT_NAMES), opset_version=opset, dynamo=True,
                          external_data=False, verbose=False,
                          dynamic_shapes={"proprio": {0: batch}, "height_map": {0: batch}})
    return path


def verify_onnx(onnx_path: str | os.PathLike, module: DeployPolicy, map_cfg: MapConfig | None = None,
                samples: int = PARITY_SAMPLES, seed: int = 1) -> float:
    """Max |onnxruntime - PyTorch| over both outputs on ``samples`` random observations (one batch)."""
    proprio, height_map = example_inputs(module, map_cfg or MapConfig(), samples, seed)
    with torch.no_grad():
        want = module(proprio, height_map)
    got = onnx_actions(make_session(onnx_path), proprio.numpy(), height_map.numpy())
    return max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, want, strict=True))


def policy_metadata(module: DeployPolicy, state: dict, env_cfg: EnvConfig, onnx_file: str) -> dict:
    """The sidecar's content (plain JSON types) for ``module`` exported from checkpoint ``state``."""
    model = g1.build_model(pd_natural_freq_hz=env_cfg.sim.pd_natural_freq_hz)
    kp, kd = g1.pd_gains(model, env_cfg.sim.pd_natural_freq_hz)
    torque_limit = [float(model.jnt_actfrcrange[model.joint(j).id, 1]) for j in g1.JOINT_NAMES]
    m = env_cfg.map
    grid = map_grid_xy_b(m)
    layout, start = [], 0
    for name, size, unit in PROPRIO_LAYOUT:
        layout.append({"name": name, "start": start, "size": size, "unit": unit})
        start += size
    return {
        "format": SIDECAR_FORMAT, "version": SIDECAR_VERSION, "model": onnx_file, "opset": OPSET,
        "encoder": state["encoder"], "k": module.k, "num_features": module.encoder.num_features,
        "checkpoint": {"iteration": int(state["iteration"]), "stage": int(state["stage"])},
        "inputs": {
            "proprio": {"shape": ["batch", PROPRIO_DIM], "dtype": "float32", "layout": layout,
                        "note": "raw values; the observation normaliser is inside the model"},
            "height_map": {"shape": ["batch", m.length_points, m.width_points, 3], "dtype": "float32",
                           "note": "per cell (x, y, z) in the yaw-aligned base frame (m): xy the nominal "
                                   "cell position (map.grid_xy), z = terrain height - base height; "
                                   "fill holes first (glad_rl.modules.fill_map_holes)"}},
        "outputs": {
            "action": {"shape": ["batch", g1.NUM_JOINTS], "note": "mean action, clipped to "
                       "[-action_clip, action_clip] (policy units); feed back as prev_action"},
            "joint_target_offset": {"shape": ["batch", g1.NUM_JOINTS], "note": "rad, action * action_scale; "
                                    "PD target = default_joint_pos + joint_target_offset"}},
        "joint_names": list(g1.JOINT_NAMES),
        "default_joint_pos": [float(v) for v in g1.STAND_JOINT_POS],
        "action_scale": [float(v) for v in module.action_scale],
        "action_clip": module.action_clip,
        "pd_gains": {"kp": [float(v) for v in kp], "kd": [float(v) for v in kd],
                     "natural_freq_hz": env_cfg.sim.pd_natural_freq_hz},
        "torque_limit": torque_limit,
        "control": {"rate_hz": 1.0 / env_cfg.sim.policy_dt, "dt_s": env_cfg.sim.policy_dt,
                    "sim_timestep_s": env_cfg.sim.timestep, "decimation": env_cfg.sim.decimation},
        "map": {**asdict(m), "x_range_m": [float(grid[0, 0, 0]), float(grid[-1, 0, 0])],
                "y_range_m": [float(grid[0, 0, 1]), float(grid[0, -1, 1])],
                "axes": "axis 0 (length_points) = x forward, ascending; axis 1 (width_points) = y left, "
                        "ascending; cell (0, 0) is rear right",
                "grid_xy": grid.tolist()},
        "imu": "base = pelvis: angular velocity from the pelvis IMU (axes of the pelvis body), gravity "
               "from its orientation quaternion (w, x, y, z; world z up)",
        "env_config": asdict(env_cfg),
    }


def export_policy(checkpoint: str | os.PathLike, out: str | os.PathLike,
                  k: int | None = None) -> ExportResult:
    """Export ``checkpoint``'s actor to ``out`` (``.onnx``) and its sidecar (``.json`` next to it).

    The exported file is loaded back with onnxruntime and compared with the PyTorch module on
    :data:`PARITY_SAMPLES` random observations; the max abs difference goes into the sidecar.

    Raises:
        ValueError: not an actor checkpoint, a ``k`` that does not apply, ``out`` not ending in .onnx,
            or an export whose outputs differ from PyTorch by 1e-4 or more.
    """
    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"output path must end in .onnx, got {str(out)!r}")
    module, state = load_deploy_policy(checkpoint, k=k)
    env_cfg = checkpoint_env_config(state)
    export_onnx(module, out, env_cfg.map)
    diff = verify_onnx(out, module, env_cfg.map)
    if not diff < 1e-4:
        raise ValueError(f"exported model differs from PyTorch by {diff:.3g} (>= 1e-4); "
                         "not writing a sidecar")
    import onnxruntime

    meta = policy_metadata(module, state, env_cfg, out.name)
    meta["parity"] = {"max_abs_diff": diff, "samples": PARITY_SAMPLES,
                      "runtime": f"onnxruntime {onnxruntime.__version__}", "torch": torch.__version__}
    side = sidecar_path(out)
    side.write_text(json.dumps(meta, indent=1))
    return ExportResult(out, side, meta)


def load_sidecar(path: str | os.PathLike) -> dict:
    """Read and check a sidecar written by :func:`export_policy`, version 1 (no ``env_config``) or 2
    (ValueError on another file)."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read policy sidecar {str(path)!r}: {err}") from err
    check_format_tag(meta, SIDECAR_FORMAT, (1, SIDECAR_VERSION), path, "policy sidecar", "sidecar")
    return meta
