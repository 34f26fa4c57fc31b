"""Evaluation: success on the test courses, attention–foothold metrics, attention pictures.

Checkpoint loading (:mod:`glad_rl.eval.policy`) and pictures (:mod:`glad_rl.eval.plots`) are imported
from their modules, so importing this package pulls in neither the training stack nor matplotlib.
"""

from glad_rl.envs.config import COURSE_NAMES, COURSE_VX
from glad_rl.eval.attention_metrics import METRIC_NAMES, attention_metrics, mean_std
from glad_rl.eval.courses import (
    EvalConfig,
    EvalPolicy,
    default_time_limit,
    evaluate,
    run_course,
)
from glad_rl.eval.tables import CourseRun, write_tables

__all__ = ["COURSE_NAMES", "COURSE_VX", "CourseRun", "EvalConfig", "EvalPolicy", "METRIC_NAMES",
           "attention_metrics", "default_time_limit", "evaluate", "mean_std", "run_course", "write_tables"]
