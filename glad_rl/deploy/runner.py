"""Reference on-robot loop: raw joint / IMU readings and a holed map in, PD position targets out.

One :meth:`PolicyRunner.step` per 20 ms control period: fill the map's holes, build the actor's
observation exactly as ``G1LocomotionEnv`` does (the same functions), run the exported ONNX model,
remember the executed action for the next observation, and return the PD targets. It needs only the
``.onnx`` file and its ``.json`` sidecar, never the training checkpoint.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from glad_rl.deploy.export import load_sidecar, make_session, onnx_actions, sidecar_path
from glad_rl.envs.observations import actor_proprio, gravity_in_base
from glad_rl.modules.map_holes import fill_map_holes

__all__ = ["RobotState", "RunnerStep", "PolicyRunner"]


@dataclass
class RobotState:
    """One reading of the robot; joints in the sidecar's ``joint_names`` order (``g1.JOINT_NAMES``).

    Attributes:
        base_quat_wxyz: (4,) pelvis orientation (w, x, y, z), world z up (IMU).
        base_ang_vel_b: (3,) rad/s pelvis angular velocity in the pelvis frame (IMU gyro).
        joint_pos: (29,) rad joint encoder positions.
        joint_vel: (29,) rad/s joint velocities.
    """

    base_quat_wxyz: np.ndarray
    base_ang_vel_b: np.ndarray
    joint_pos: np.ndarray
    joint_vel: np.ndarray


@dataclass(frozen=True)
class RunnerStep:
    """What one control step computed (all float32 numpy).

    Attributes:
        joint_targets: (29,) rad PD position targets (``default_joint_pos + joint_target_offset``); the
            PD gains are the sidecar's ``pd_gains``.
        action: (29,) executed action, policy units (the next observation's ``prev_action``).
        proprio: (96,) the observation the policy saw (raw, before the in-model normaliser).
        height_map: (33, 21, 3) the map the policy saw, holes filled.
    """

    joint_targets: np.ndarray
    action: np.ndarray
    proprio: np.ndarray
    height_map: np.ndarray


def _vector(name: str, value, size: int) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(value, dtype=np.float32))
    if tuple(t.shape) != (size,):
        raise ValueError(f"{name} must have shape ({size},), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} contains NaN or inf: {t.tolist()}")
    return t


class PolicyRunner:
    """Runs an exported policy for one robot.

    Args:
        onnx_path: the model written by ``recipes/export_policy.py``.
        sidecar: its ``.json`` (default: next to the model, same stem).
        threads: onnxruntime intra-op threads (1 = one CPU core).

    Attributes:
        meta: the sidecar dict.
        map_grid_xy: (33, 21, 2) base-frame xy (m) at which to sample the robot's elevation map.
    """

    def __init__(self, onnx_path: str | os.PathLike, sidecar: str | os.PathLike | None = None,
                 threads: int = 1):
        self.meta = load_sidecar(sidecar_path(onnx_path) if sidecar is None else Path(sidecar))
        self.session = make_session(onnx_path, threads=threads)
        self.num_joints = len(self.meta["joint_names"])
        self.default_joint_pos = torch.tensor(self.meta["default_joint_pos"], dtype=torch.float32)
        m = self.meta["map"]
        self.map_shape = (m["length_points"], m["width_points"], 3)
        self.map_grid_xy = np.asarray(m["grid_xy"], dtype=np.float32)
        self.prev_action = torch.zeros(self.num_joints)

    def reset(self) -> None:
        """Start of an episode: the previous action is zero (as after an env reset)."""
        self.prev_action = torch.zeros(self.num_joints)

    def observe(self, state: RobotState, command) -> np.ndarray:
        """(96,) raw actor proprio for ``state`` and ``command`` (vx m/s, vy m/s, yaw rate rad/s)."""
        nj = self.num_joints
        quat = _vector("base_quat_wxyz", state.base_quat_wxyz, 4)
        norm = float(quat.norm())
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(f"base_quat_wxyz must be a unit quaternion, got norm {norm:.6f}")
        proprio = actor_proprio(_vector("base_ang_vel_b", state.base_ang_vel_b, 3), gravity_in_base(quat),
                                _vector("command", command, 3), _vector("joint_pos", state.joint_pos, nj),
                                _vector("joint_vel", state.joint_vel, nj), self.prev_action,
                                self.default_joint_pos)
        return proprio.numpy()

    def fill_map(self, height_map, valid: np.ndarray | None = None) -> np.ndarray:
        """(33, 21, 3) base-frame map with holes -> holes filled from neighbouring cells.

        ``valid`` (33, 21) bool marks measured cells; by default a cell is a hole where its z is not
        finite (NaN, as elevation mappers report unknown cells).
        """
        hmap = torch.as_tensor(np.asarray(height_map, dtype=np.float32))
        if tuple(hmap.shape) != self.map_shape:
            raise ValueError(f"height_map must have shape {self.map_shape}, got {tuple(hmap.shape)}")
        if valid is None:
            mask = torch.isfinite(hmap[..., 2])
        else:
            mask = torch.as_tensor(np.asarray(valid, dtype=bool))
        return fill_map_holes(hmap, mask).numpy()

    def step(self, state: RobotState, command, height_map, valid: np.ndarray | None = None) -> RunnerStep:
        """One control period: observation -> policy -> PD targets; remembers the action."""
        proprio = self.observe(state, command)
        filled = self.fill_map(height_map, valid)
        action, offset = onnx_actions(self.session, proprio[None], filled[None])
        self.prev_action = torch.from_numpy(action[0].copy())
        targets = (self.default_joint_pos + torch.from_numpy(offset[0])).numpy()
        return RunnerStep(joint_targets=targets, action=action[0], proprio=proprio, height_map=filled)
