"""Terrain: one ``HeightGrid`` read by physics (MuJoCo hfield) and perception (torch sampler), the
sub-terrain generators of both training stages, the ten-level layout and the four test courses."""

from glad_rl.envs.terrain.courses import (
    COURSE_NAMES,
    TestCourse,
    TestCourseSet,
    make_test_course,
    make_test_courses,
)
from glad_rl.envs.terrain.generators import PIT_DEPTH, STAGE_TYPES, TERRAIN_TYPES, TerrainType, terrain_type
from glad_rl.envs.terrain.grid import MAX_HFIELD_CELLS, HeightGrid
from glad_rl.envs.terrain.layout import TerrainLayout

__all__ = ["COURSE_NAMES", "MAX_HFIELD_CELLS", "PIT_DEPTH", "STAGE_TYPES", "TERRAIN_TYPES", "HeightGrid",
           "TerrainLayout", "TerrainType", "TestCourse", "TestCourseSet", "make_test_course",
           "make_test_courses", "terrain_type"]
