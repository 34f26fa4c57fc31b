"""Unitree's ``unitree_hg`` low-level messages (``LowCmd_``, ``LowState_``) for Cyclone DDS, and their CRC.

The IDL types mirror ``unitree_sdk2_python/unitree_sdk2py/idl/unitree_hg/msg/dds_/`` field for field (same
type names, ``@final``, sequential ids), so they are wire-compatible with the robot's C++ SDK. They are
written here because Unitree's Python SDK as published on PyPI (``unitree-sdk2`` 1.0.1) does not import.
Needs the ``cyclonedds`` Python binding 0.10.x (the ``g1`` extra; see ``glad_rl.deploy.dds``).

CRC: the robot checks ``LowCmd_.crc`` and drops a command whose CRC is wrong; the SDK checks
``LowState_.crc`` too. It is Unitree's ``crc32_core`` (``unitree_sdk2`` ``dds_wrapper/common/crc.h``): over
the message packed as its C struct (``cdr.LOWCMD_C``; the ``struct`` formats of
``unitree_sdk2py/utils/crc.py`` describe the same bytes), read as
little-endian 32-bit words, without the trailing CRC word; each word MSB first, poly 0x04C11DB7, init
0xFFFFFFFF, no reflection, no final XOR, i.e. CRC-32/MPEG-2 of the words' big-endian bytes. It is computed
here with ``zlib.crc32`` (the reflected CRC-32) on bit-reversed bytes, whose bit-reversed result XOR
0xFFFFFFFF is exactly that (C speed instead of a Python bit loop at 500 Hz).
"""

# No ``from __future__ import annotations``: cyclonedds resolves the field types at class creation.
import zlib
from dataclasses import dataclass

import cyclonedds.idl as idl
import cyclonedds.idl.annotations as annotate
import cyclonedds.idl.types as types
import numpy as np

from glad_rl.deploy.cdr import LOWCMD_C, LOWSTATE_C
from glad_rl.deploy.g1_motors import NUM_IDL_MOTORS

__all__ = [
    "MotorCmd_",
    "LowCmd_",
    "IMUState_",
    "MotorState_",
    "LowState_",
    "HeightMap_",
    "new_lowcmd",
    "new_lowstate",
    "crc32_core",
    "lowcmd_crc",
    "lowstate_crc",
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


def new_lowcmd() -> LowCmd_:
    """An all-zero ``LowCmd_`` (``unitree_hg_msg_dds__LowCmd_`` of the Python SDK)."""
    return LowCmd_(
        0, 0, [MotorCmd_(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0) for _ in range(NUM_IDL_MOTORS)], [0, 0, 0, 0], 0
    )


def new_lowstate() -> LowState_:
    """An all-zero ``LowState_`` (``unitree_hg_msg_dds__LowState_`` of the Python SDK)."""
    motor = [
        MotorState_(0, 0.0, 0.0, 0.0, 0.0, [0, 0], 0.0, [0, 0], 0, [0, 0, 0, 0])
        for _ in range(NUM_IDL_MOTORS)
    ]
    return LowState_(
        [0, 0],
        0,
        0,
        0,
        IMUState_([0.0] * 4, [0.0] * 3, [0.0] * 3, [0.0] * 3, 0),
        motor,
        [0] * 40,
        [0, 0, 0, 0],
        0,
    )


# Bit reversal of every byte value, for the zlib form of the MSB-first CRC.
_REVERSE_BITS = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def crc32_core(words: np.ndarray) -> int:
    """Unitree's ``crc32_core`` of (n,) uint32 ``words`` (each MSB first; CRC-32/MPEG-2)."""
    data = np.asarray(words, dtype=np.uint32).astype(">u4").tobytes()
    reflected = zlib.crc32(data.translate(_REVERSE_BITS)) ^ 0xFFFFFFFF
    return int(f"{reflected:032b}"[::-1], 2)


def lowcmd_crc(values: dict) -> int:
    """The CRC the robot expects in ``LowCmd_.crc``, for a ``LowCmd_`` as :data:`~glad_rl.deploy.cdr.LOWCMD`
    fields (``{path: array}``; absent fields are zero)."""
    return crc32_core(np.frombuffer(LOWCMD_C.encode(values), dtype="<u4")[:-1])


def lowstate_crc(values: dict) -> int:
    """The CRC a ``LowState_`` must carry, for its :data:`~glad_rl.deploy.cdr.LOWSTATE` fields."""
    return crc32_core(np.frombuffer(LOWSTATE_C.encode(values), dtype="<u4")[:-1])
