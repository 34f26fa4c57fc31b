"""Evaluation: success on the test courses, attention–foothold metrics, attention pictures."""

from glad_rl.eval.attention_metrics import METRIC_NAMES, attention_metrics, mean_std

__all__ = ["METRIC_NAMES", "attention_metrics", "mean_std"]
