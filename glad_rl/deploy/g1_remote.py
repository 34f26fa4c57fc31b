"""The G1's wireless remote as ``LowState_.wireless_remote`` (40 bytes) carries it: the key word and the four
stick axes, and the velocity command the sticks give the policy.

Layout from unitree_rl_gym ``deploy/deploy_real/common/remote_controller.py``: the key word is
``uint16`` little-endian at bytes 2-3 (bit ``KeyMap`` below), the sticks ``float32`` little-endian at
``lx`` 4, ``rx`` 8, ``ry`` 12, ``ly`` 20, each in [-1, 1]. Its ``deploy_real.py`` commands
``(ly, -lx, -rx)`` times a per-axis maximum; :class:`StickCommand` does the same, limited to what the
policy was trained on.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

__all__ = ["BUTTONS", "STICK_OFFSETS", "REMOTE_BYTES", "remote_sticks", "encode_remote", "StickCommand",
           "check_trained_range"]

#: Bits of the key word, unitree_rl_gym ``KeyMap`` (start 2, select 3, A 8).
BUTTONS = {"start": 1 << 2, "select": 1 << 3, "A": 1 << 8}
#: Byte offset of each stick's float32 in ``wireless_remote``.
STICK_OFFSETS = {"lx": 4, "rx": 8, "ry": 12, "ly": 20}
REMOTE_BYTES = 40


def remote_sticks(wireless_remote) -> dict[str, float]:
    """``{"lx", "rx", "ry", "ly"}`` of a ``wireless_remote`` (40 bytes or a uint8 array), as sent."""
    data = wireless_remote
    if not isinstance(data, bytes):
        data = np.asarray(data, dtype=np.uint8).tobytes()
    return {name: struct.unpack_from("<f", data, at)[0] for name, at in STICK_OFFSETS.items()}


def encode_remote(buttons: int = 0, **sticks: float) -> np.ndarray:
    """(40,) uint8 ``wireless_remote`` with the key word ``buttons`` and the named sticks (others 0)."""
    unknown = set(sticks) - set(STICK_OFFSETS)
    if unknown:
        raise ValueError(f"unknown stick(s) {sorted(unknown)}; the remote has {sorted(STICK_OFFSETS)}")
    data = bytearray(REMOTE_BYTES)
    struct.pack_into("<H", data, 2, buttons)
    for name, value in sticks.items():
        struct.pack_into("<f", data, STICK_OFFSETS[name], value)
    return np.frombuffer(bytes(data), dtype=np.uint8).copy()


@dataclass(frozen=True)
class StickCommand:
    """The policy's command ``(vx m/s, vy m/s, yaw rate rad/s)`` from the sticks: ``(ly, -lx, -rx)`` as in
    unitree_rl_gym's ``deploy_real.py``, each clipped to [-1, 1], zero inside ``deadzone`` (ours: a stick at
    rest reads a few hundredths) and scaled by its maximum. vx only forward: the paper trains vx in
    [0, 1.5] m/s with vy = 0, so ``max_vy`` defaults to 0 and a pulled-back stick reads 0.

    Args:
        max_vx: vx at full forward deflection, m/s (default 1.0: the paper's test-course command).
        max_vy: vy at full deflection, m/s.
        max_yaw_rate: yaw rate at full deflection, rad/s (default 0.5: the training heading controller's
            limit in the ``walk`` preset).
        deadzone: stick magnitude read as 0.
    """

    max_vx: float = 1.0
    max_vy: float = 0.0
    max_yaw_rate: float = 0.5
    deadzone: float = 0.05

    def __post_init__(self):
        for name in ("max_vx", "max_vy", "max_yaw_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not 0 <= self.deadzone < 1:
            raise ValueError(f"deadzone must be in [0, 1), got {self.deadzone}")

    def _axis(self, value: float) -> float:
        value = min(1.0, max(-1.0, value))
        return 0.0 if abs(value) < self.deadzone else value

    def __call__(self, sticks: dict[str, float]) -> np.ndarray:
        """(3,) float32 command of :func:`remote_sticks`' values; ValueError naming a non-finite stick."""
        for name in ("lx", "rx", "ly"):
            if not math.isfinite(sticks[name]):
                raise ValueError(f"remote stick {name} is not finite ({sticks[name]})")
        vx = max(0.0, self._axis(sticks["ly"])) * self.max_vx
        vy = self._axis(-sticks["lx"]) * self.max_vy
        yaw = self._axis(-sticks["rx"]) * self.max_yaw_rate
        return np.array([vx, vy, yaw], dtype=np.float32)


def check_trained_range(meta: dict, vx: tuple[float, float], yaw_rate: float, vy: float = 0.0) -> None:
    """ValueError if commands with vx in ``vx`` (lo, hi) m/s, ``|yaw rate| <= yaw_rate`` rad/s and
    ``|vy| <= vy`` go beyond what the policy of sidecar ``meta`` was trained on (its
    ``env_config["commands"]``: vx in ``vx_range``, vy 0, the heading controller's ``yaw_rate_limit``); no
    check for a sidecar without it."""
    trained = (meta.get("env_config") or {}).get("commands")
    if trained is None:
        return
    lo, hi = trained["vx_range"]
    if vx[0] < lo or vx[1] > hi:
        raise ValueError(f"vx up to {vx[1]} (from {vx[0]}) m/s is outside the trained vx range [{lo}, {hi}]")
    if yaw_rate > trained["yaw_rate_limit"]:
        raise ValueError(f"yaw rate {yaw_rate} rad/s is above the trained limit {trained['yaw_rate_limit']}")
    if vy != 0.0:
        raise ValueError(f"vy {vy} m/s: the policy was trained with vy = 0")
