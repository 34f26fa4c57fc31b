"""The G1's low-level messages as numpy fields, free of DDS: Unitree's CRC, a ``LowState_`` as a
:class:`~glad_rl.deploy.g1_safety.G1Reading`, a :class:`~glad_rl.deploy.g1_safety.MotorCommand` as a
``LowCmd_``. The bridge, the simulated G1 and the lock-step rehearsal all go through these functions.

CRC: the robot checks ``LowCmd_.crc`` and drops a command whose CRC is wrong; the SDK checks
``LowState_.crc`` too. It is Unitree's ``crc32_core`` (``unitree_sdk2`` ``dds_wrapper/common/crc.h``): over
the message packed as its C struct (:data:`~glad_rl.deploy.cdr.LOWCMD_C`; the ``struct`` formats of
``unitree_sdk2py/utils/crc.py`` describe the same bytes), read as little-endian 32-bit words, without the
trailing CRC word; each word MSB first, poly 0x04C11DB7, init 0xFFFFFFFF, no reflection, no final XOR, i.e.
CRC-32/MPEG-2 of the words' big-endian bytes. It is computed with ``zlib.crc32`` (the reflected CRC-32) on
bit-reversed bytes, whose bit-reversed result XOR 0xFFFFFFFF is exactly that (C speed instead of a Python bit
loop at 500 Hz; no maintained package computes this variant).
"""

from __future__ import annotations

import zlib

import numpy as np

from glad_rl.deploy.cdr import LOWCMD, LOWCMD_C, LOWSTATE, LOWSTATE_C
from glad_rl.deploy.g1_motors import MODE_PR, MOTOR_ENABLE, NUM_IDL_MOTORS
from glad_rl.deploy.g1_safety import G1Reading, MotorCommand

__all__ = [
    "crc32_core",
    "lowcmd_crc",
    "lowstate_crc",
    "decode_lowstate",
    "reading_from_lowstate",
    "lowcmd_values",
    "encode_lowcmd",
]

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


def decode_lowstate(data: bytes) -> dict | None:
    """The :data:`~glad_rl.deploy.cdr.LOWSTATE` fields of a serialized ``LowState_``, or None when its CRC is
    wrong (the SDK's examples drop such a state)."""
    msg = LOWSTATE.decode(data)
    return msg if int(msg["crc"]) == lowstate_crc(msg) else None


def reading_from_lowstate(msg: dict, received_s: float, num_motors: int = 29) -> G1Reading:
    """A ``LowState_`` (its :data:`~glad_rl.deploy.cdr.LOWSTATE` fields) as a :class:`G1Reading` (motor
    order, the first ``num_motors``) that arrived at ``received_s``."""
    n = num_motors
    return G1Reading(
        q=msg["motor_state.q"][:n].astype(np.float64),
        dq=msg["motor_state.dq"][:n].astype(np.float64),
        quat=msg["imu_state.quaternion"].astype(np.float64),
        gyro=msg["imu_state.gyroscope"].astype(np.float64),
        temperature=msg["motor_state.temperature"][:n].astype(np.float64),
        mode_pr=int(msg["mode_pr"]),
        mode_machine=int(msg["mode_machine"]),
        tick=int(msg["tick"]),
        wireless_remote=msg["wireless_remote"].tobytes(),
        received_s=received_s,
    )


def lowcmd_values(command: MotorCommand, mode_machine: int) -> dict:
    """The ``LowCmd_`` fields for ``command`` (n motors; the other slots zero and disabled): PR mode, motors
    enabled (``init_cmd_hg`` of unitree_rl_gym's ``deploy_real``), ``mode_machine`` echoed, Unitree's CRC."""
    n = len(command.q)
    pad = np.zeros(NUM_IDL_MOTORS - n)
    values = {
        "mode_pr": MODE_PR,
        "mode_machine": mode_machine,
        "motor_cmd.mode": np.r_[np.full(n, MOTOR_ENABLE), pad],
        **{f"motor_cmd.{k}": np.r_[getattr(command, k), pad] for k in ("q", "dq", "tau", "kp", "kd")},
    }
    values["crc"] = lowcmd_crc(values)
    return values


def encode_lowcmd(command: MotorCommand, mode_machine: int) -> tuple[bytes, int]:
    """The serialized ``LowCmd_`` for ``command`` (see :func:`lowcmd_values`) and its CRC."""
    values = lowcmd_values(command, mode_machine)
    return LOWCMD.encode(values), int(values["crc"])
