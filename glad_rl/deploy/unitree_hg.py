"""Unitree's ``unitree_hg`` low-level messages (``LowCmd_``, ``LowState_``) for Cyclone DDS.

The IDL types mirror ``unitree_sdk2_python/unitree_sdk2py/idl/unitree_hg/msg/dds_/`` field for field (same
type names, ``@final``, sequential ids), so they are wire-compatible with the robot's C++ SDK. They are
written here because Unitree's Python SDK as published on PyPI (``unitree-sdk2`` 1.0.1) does not import.
Needs the ``cyclonedds`` Python binding 0.10.x (the ``g1`` extra; see ``glad_rl.deploy.dds``).

The CRC and the numpy form of the two messages: :mod:`glad_rl.deploy.g1_messages`.
"""

# No ``from __future__ import annotations``: cyclonedds resolves the field types at class creation.
from dataclasses import dataclass

import cyclonedds.idl as idl
import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as types

from glad_rl.deploy.g1_motors import NUM_IDL_MOTORS

__all__ = [
    "MotorCmd_",
    "LowCmd_",
    "IMUState_",
    "MotorState_",
    "LowState_",
    "HeightMap_",
]


@dataclass
@annotate.final
@annotate.autoid("sequential")
class MotorCmd_(idl.IdlStruct, typename="unitree_hg.msg.dds_.MotorCmd_"):
    mode: types.uint8
    q: types.float32
    dq: types.float32
    tau: types.float32
    kp: types.float32
    kd: types.float32
    reserve: types.uint32


@dataclass
@annotate.final
@annotate.autoid("sequential")
class LowCmd_(idl.IdlStruct, typename="unitree_hg.msg.dds_.LowCmd_"):
    mode_pr: types.uint8
    mode_machine: types.uint8
    motor_cmd: types.array[MotorCmd_, NUM_IDL_MOTORS]
    reserve: types.array[types.uint32, 4]
    crc: types.uint32


@dataclass
@annotate.final
@annotate.autoid("sequential")
class IMUState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.IMUState_"):
    quaternion: types.array[types.float32, 4]
    gyroscope: types.array[types.float32, 3]
    accelerometer: types.array[types.float32, 3]
    rpy: types.array[types.float32, 3]
    temperature: types.int16


@dataclass
@annotate.final
@annotate.autoid("sequential")
class MotorState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.MotorState_"):
    mode: types.uint8
    q: types.float32
    dq: types.float32
    ddq: types.float32
    tau_est: types.float32
    temperature: types.array[types.int16, 2]
    vol: types.float32
    sensor: types.array[types.uint32, 2]
    motorstate: types.uint32
    reserve: types.array[types.uint32, 4]


@dataclass
@annotate.final
@annotate.autoid("sequential")
class LowState_(idl.IdlStruct, typename="unitree_hg.msg.dds_.LowState_"):
    version: types.array[types.uint32, 2]
    mode_pr: types.uint8
    mode_machine: types.uint8
    tick: types.uint32
    imu_state: IMUState_
    motor_state: types.array[MotorState_, NUM_IDL_MOTORS]
    wireless_remote: types.array[types.uint8, 40]
    reserve: types.array[types.uint32, 4]
    crc: types.uint32


@dataclass
@annotate.final
class HeightMap_(idl.IdlStruct, typename="glad_rl.msg.HeightMap_"):
    """glad_rl's own map topic (not Unitree's): ``seq`` and the (33, 21, 3) base-frame map, C order (m)."""

    seq: types.uint32
    data: types.sequence[types.float32]

