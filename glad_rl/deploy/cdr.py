"""Fast CDR (XCDR1, little-endian) encoding of the ``unitree_hg`` low-level messages with numpy.

Written here because the ``cyclonedds`` 0.10.2 Python serializer takes ~0.4 ms per ``LowState_`` (35
nested structs field by field in Python; ``benchmarks/g1_latency.py``): a fifth of a core at the robot's
500 Hz, and jitter in the control loop. A :class:`CdrLayout` computes once where every field lies in the
CDR stream (each primitive aligned to its size from the start of the payload, after the 4-byte encapsulation
header; no padding at a struct's end) and reads / writes all fields of a message as numpy arrays (~25 µs).
The bytes are those ``cyclonedds`` writes (tested against its own serializer); :mod:`glad_rl.deploy.dds`
hands them to Cyclone. This module needs numpy only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CdrLayout", "LOWSTATE", "LOWCMD", "LOWSTATE_C", "LOWCMD_C"]

_HEADER = b"\x00\x01\x00\x00"  # CDR_LE, options 0

IMU_STATE = (
    ("quaternion", "f4", 4),
    ("gyroscope", "f4", 3),
    ("accelerometer", "f4", 3),
    ("rpy", "f4", 3),
    ("temperature", "i2", 1),
)
MOTOR_STATE = (
    ("mode", "u1", 1),
    ("q", "f4", 1),
    ("dq", "f4", 1),
    ("ddq", "f4", 1),
    ("tau_est", "f4", 1),
    ("temperature", "i2", 2),
    ("vol", "f4", 1),
    ("sensor", "u4", 2),
    ("motorstate", "u4", 1),
    ("reserve", "u4", 4),
)
MOTOR_CMD = (
    ("mode", "u1", 1),
    ("q", "f4", 1),
    ("dq", "f4", 1),
    ("tau", "f4", 1),
    ("kp", "f4", 1),
    ("kd", "f4", 1),
    ("reserve", "u4", 1),
)
LOWSTATE_SPEC = (
    ("version", "u4", 2),
    ("mode_pr", "u1", 1),
    ("mode_machine", "u1", 1),
    ("tick", "u4", 1),
    ("imu_state", IMU_STATE, 1),
    ("motor_state", MOTOR_STATE, 35),
    ("wireless_remote", "u1", 40),
    ("reserve", "u4", 4),
    ("crc", "u4", 1),
)
LOWCMD_SPEC = (
    ("mode_pr", "u1", 1),
    ("mode_machine", "u1", 1),
    ("motor_cmd", MOTOR_CMD, 35),
    ("reserve", "u4", 4),
    ("crc", "u4", 1),
)


class CdrLayout:
    """Where each field of a final struct ``spec`` lies in its CDR payload (or, ``c_struct``, in the C struct
    the robot's CRC is computed over: nested structs aligned to their widest member and padded to it).

    ``spec``: ``(name, type, count)`` rows, ``type`` a numpy scalar code or a nested spec. Fields are named by
    path (``"imu_state.quaternion"``, ``"motor_state.q"``); a field inside an array of structs has shape
    (count, inner count) or (count,).
    """

    def __init__(self, spec, c_struct: bool = False):
        self.fields: dict[str, tuple[np.dtype, np.ndarray, tuple[int, ...]]] = {}
        offsets: dict[str, list[int]] = {}
        dtypes: dict[str, np.dtype] = {}
        shapes: dict[str, tuple[int, ...]] = {}

        def align(rows) -> int:
            return max(align(k) if isinstance(k, tuple) else np.dtype(k).itemsize for _, k, _ in rows)

        def walk(rows, pos: int, prefix: str, outer: tuple[int, ...]) -> int:
            for name, kind, count in rows:
                path = prefix + name
                if isinstance(kind, tuple):
                    a = align(kind) if c_struct else 1
                    for _ in range(count):
                        pos += -pos % a
                        pos = walk(kind, pos, path + ".", outer + ((count,) if count > 1 else ()))
                        pos += -pos % a
                    continue
                dtype = np.dtype("<" + kind)
                pos += -pos % dtype.itemsize
                offsets.setdefault(path, []).extend(pos + dtype.itemsize * k for k in range(count))
                dtypes[path], shapes[path] = dtype, outer + ((count,) if count > 1 else ())
                pos += dtype.itemsize * count
            return pos

        self.size = walk(spec, 0, "", ())
        self.header = b"" if c_struct else _HEADER
        for path, offs in offsets.items():
            dtype = dtypes[path]
            index = (np.asarray(offs)[:, None] + np.arange(dtype.itemsize)).ravel() + len(self.header)
            self.fields[path] = (dtype, index, shapes[path])
        self.zero = self.header + bytes(self.size + (-self.size % 4))

    def decode(self, data: bytes, names=None) -> dict[str, np.ndarray]:
        """``{path: array}`` of ``names`` (default all) from a serialized sample."""
        raw = np.frombuffer(data, dtype=np.uint8)
        if raw.size < len(self.header) + self.size or bytes(raw[:2]) != self.header[:2]:
            raise ValueError(f"not a little-endian CDR sample of {self.size} bytes ({raw.size} bytes)")
        out = {}
        for path in names or self.fields:
            dtype, index, shape = self.fields[path]
            out[path] = raw[index].view(dtype).reshape(shape) if shape else raw[index].view(dtype)[0]
        return out

    def encode(self, values: dict) -> bytes:
        """A serialized sample with ``values`` ({path: array-like}); other fields zero."""
        raw = np.frombuffer(bytearray(self.zero), dtype=np.uint8)
        for path, value in values.items():
            dtype, index, shape = self.fields[path]
            raw[index] = np.ascontiguousarray(value, dtype=dtype).reshape(-1).view(np.uint8)
        return raw.tobytes()


LOWSTATE, LOWCMD = CdrLayout(LOWSTATE_SPEC), CdrLayout(LOWCMD_SPEC)
LOWSTATE_C, LOWCMD_C = CdrLayout(LOWSTATE_SPEC, c_struct=True), CdrLayout(LOWCMD_SPEC, c_struct=True)
