"""The layout of the elevation map an encoder reads: one explicit argument, no default numbers.

The modules know nothing about the env (``docs/ARCHITECTURE.md``, "Layers and files"), so they hold no copy
of its map numbers either: whoever builds an encoder says which map it reads. For the G1 env that is the
env's ``MapConfig`` (``glad_rl.envs.config``, the one owner of the paper's 33 x 21 at 0.05 m), which
:meth:`MapGeometry.of` accepts as it is; for another scan, a :class:`MapGeometry`.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass

__all__ = ["MapGeometry"]

#: The fields of an env ``MapConfig`` that :meth:`MapGeometry.of` reads.
_MAP_CONFIG_FIELDS = ("length_points", "width_points", "resolution", "x_offset")


@dataclass(frozen=True)
class MapGeometry:
    """A regular scan grid in the yaw-aligned base frame.

    Attributes:
        shape: (L, W) scan points, x forward along L, y left along W.
        resolution: spacing of the scan points (m).
        center_xy: base-frame xy (m) of the grid centre.

    Raises:
        ValueError: a non-positive shape or resolution, or a non-finite centre, naming the value.
    """

    shape: tuple[int, int]
    resolution: float
    center_xy: tuple[float, float]

    def __post_init__(self) -> None:
        try:
            shape = tuple(operator.index(n) for n in self.shape)
        except TypeError:
            shape = ()
        if len(shape) != 2 or min(shape) < 1:
            raise ValueError(f"map shape must be two positive ints (L, W), got {self.shape!r}")
        if not (isinstance(self.resolution, int | float) and self.resolution > 0
                and math.isfinite(self.resolution)):
            raise ValueError(f"map resolution must be a positive number of metres, got {self.resolution!r}")
        center = tuple(self.center_xy)
        if len(center) != 2 or not all(isinstance(c, int | float) and math.isfinite(c) for c in center):
            raise ValueError(f"map center_xy must be two finite numbers (m), got {self.center_xy!r}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "center_xy", (float(center[0]), float(center[1])))

    @classmethod
    def of(cls, spec) -> MapGeometry:
        """``spec`` as a :class:`MapGeometry`: itself, or an env ``MapConfig`` (anything with its
        ``length_points``, ``width_points``, ``resolution`` and ``x_offset``; the grid is centred on
        y = 0). Raises TypeError naming ``spec`` otherwise."""
        if isinstance(spec, MapGeometry):
            return spec
        if all(hasattr(spec, name) for name in _MAP_CONFIG_FIELDS):
            return cls((spec.length_points, spec.width_points), spec.resolution, (spec.x_offset, 0.0))
        raise TypeError(f"map geometry must be a MapGeometry or an env MapConfig (with "
                        f"{', '.join(_MAP_CONFIG_FIELDS)}), got {spec!r}")
