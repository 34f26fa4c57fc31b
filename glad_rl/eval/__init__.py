"""Evaluation: success on the test courses, attention–foothold metrics, attention pictures.

:func:`load_eval_policies` loads on first use (PEP 562) and the pictures (:mod:`glad_rl.eval.plots`) are
imported from their module, so importing this package pulls in neither the training stack nor matplotlib.
"""

from glad_rl._lazy import lazy_exports
from glad_rl.envs.config import COURSE_NAMES, COURSE_VX
from glad_rl.eval.attention_metrics import METRIC_NAMES, attention_metrics, mean_std
from glad_rl.eval.attention_probe import AttentionProbe
from glad_rl.eval.courses import (
    EvalConfig,
    EvalPolicy,
    default_time_limit,
    evaluate,
    run_course,
)
from glad_rl.eval.tables import CourseRun, write_tables

__all__ = ["AttentionProbe", "COURSE_NAMES", "COURSE_VX", "CourseRun", "EvalConfig", "EvalPolicy",
           "METRIC_NAMES", "attention_metrics", "default_time_limit", "evaluate", "load_eval_policies",
           "mean_std", "run_course", "write_tables"]
__getattr__, __dir__ = lazy_exports(__name__, {"load_eval_policies": "eval_policies"})
