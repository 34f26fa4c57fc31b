"""Terrain: one ``HeightGrid`` read by physics (MuJoCo hfield) and perception (torch sampler)."""

from glad_rl.envs.terrain.grid import MAX_HFIELD_CELLS, HeightGrid

__all__ = ["MAX_HFIELD_CELLS", "HeightGrid"]
