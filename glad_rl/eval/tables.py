"""Course-evaluation records and their writers: markdown like the paper's Tables I and II, CSV, JSON."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from glad_rl.eval.attention_metrics import METRIC_NAMES


@dataclass
class CourseRun:
    """One policy on one course under one seed.

    Attributes:
        label: row name of the policy, e.g. ``"glad (K=32)"``.
        course: test-course name, ``"a"``..``"d"``.
        seed: evaluation seed (terrain instances and simulator randomisation).
        success: (n_robots,) bool, finish line crossed without a fall or non-foot contact in time.
        failure_counts: robots per failure cause (``"fell"``, ``"undesired_contact"``, ``"terminated"``,
            ``"truncated"``, ``"time_limit"``, ``"nan_reset"``); a robot counts once, by its first cause.
        metrics: attention–foothold metric name -> (n_events,) values over this run's touchdowns
            (empty when the encoder has no local attention).
        progress_m: (n_robots,) m past the start line, clipped to the course's 10 m, of the farthest
            point each robot's base reached in its first attempt (empty when not recorded).
    """

    label: str
    course: str
    seed: int
    success: np.ndarray
    failure_counts: dict[str, int] = field(default_factory=dict)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    progress_m: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def success_rate(self) -> float:
        """Fraction of robots that succeeded, in [0, 1]."""
        return float(np.mean(self.success)) if len(self.success) else float("nan")

    @property
    def mean_progress_m(self) -> float:
        """Mean over robots of :attr:`progress_m` (m); NaN when not recorded."""
        return float(np.mean(self.progress_m)) if len(self.progress_m) else float("nan")


def strict_json(obj) -> str:
    """``obj`` as indented, valid JSON: every NaN or infinite float (a mean over nothing) becomes ``null``
    (Python's ``json`` would write a bare ``NaN``, which JSON does not have)."""
    def clean(x):
        if isinstance(x, float):
            return x if math.isfinite(x) else None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(obj), indent=2, allow_nan=False)


def _labels(runs: list[CourseRun]) -> list[str]:
    return list(dict.fromkeys(r.label for r in runs))


def _courses(runs: list[CourseRun]) -> list[str]:
    return sorted({r.course for r in runs})


def _over_seeds(runs: list[CourseRun], value) -> dict[str, dict[str, tuple[float, float, int]]]:
    """label -> course -> (mean, std over seeds, number of seeds) of ``value(run)`` (a NaN value, a run
    without robots, makes that mean NaN).

    The std is the sample standard deviation over seeds (ddof=1; 0 for a single seed).
    """
    out: dict[str, dict[str, tuple[float, float, int]]] = {}
    for label in _labels(runs):
        out[label] = {}
        for course in _courses(runs):
            vals = [value(r) for r in runs if r.label == label and r.course == course]
            if vals:
                std = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
                out[label][course] = (float(np.mean(vals)), std, len(vals))
    return out


def success_summary(runs: list[CourseRun]) -> dict[str, dict[str, tuple[float, float, int]]]:
    """label -> course -> (mean %, std % over seeds, number of seeds) of the success rate."""
    return _over_seeds(runs, lambda r: 100.0 * r.success_rate)


def progress_summary(runs: list[CourseRun]) -> dict[str, dict[str, tuple[float, float, int]]]:
    """label -> course -> (mean m, std m over seeds, number of seeds) of the robots' mean progress past the
    start line; runs without a progress record are left out."""
    return _over_seeds([r for r in runs if len(r.progress_m)], lambda r: r.mean_progress_m)


def metrics_summary(runs: list[CourseRun]) -> dict[str, dict[str, tuple[float, float, int]]]:
    """label -> metric -> (mean, std, number of touchdown events), pooled over all courses and seeds.

    Like the paper's Table II: statistics over all touchdown events of the four courses
    (population std over events). Labels without attention metrics are left out.
    """
    out: dict[str, dict[str, tuple[float, float, int]]] = {}
    for label in _labels(runs):
        pooled = {m: np.concatenate([r.metrics[m] for r in runs if r.label == label and m in r.metrics] or
                                    [np.zeros(0)]) for m in METRIC_NAMES}
        if all(len(v) == 0 for v in pooled.values()):
            continue
        out[label] = {m: (float(v.mean()), float(v.std()), len(v)) for m, v in pooled.items()}
    return out


def _pm(mean: float, std: float, digits: int) -> str:
    if math.isnan(mean):
        return "n/a"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _course_markdown(summary: dict[str, dict[str, tuple[float, float, int]]], courses: list[str],
                     digits: int) -> str:
    lines = ["| Method | " + " | ".join(courses) + " |", "|---" * (len(courses) + 1) + "|"]
    for label, per_course in summary.items():
        cells = [_pm(*per_course[c][:2], digits) if c in per_course else "–" for c in courses]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def success_markdown(runs: list[CourseRun]) -> str:
    """Table I: mean success rate (%) ± std over seeds, one row per policy, one column per course."""
    return _course_markdown(success_summary(runs), _courses(runs), 2)


def progress_markdown(runs: list[CourseRun]) -> str:
    """Progress past the start line (m of the 10 m course) in the first attempt, mean ± std over seeds."""
    return _course_markdown(progress_summary(runs), _courses(runs), 2)


_METRIC_HEADERS = {"D_attn": "D_attn (m) ↓", "D_peak": "D_peak (m) ↓", "A_peak": "A_peak ↑", "H": "H ↓",
                   "N_eq": "N_eq ↓"}
_METRIC_DIGITS = {"D_attn": 3, "D_peak": 3, "A_peak": 3, "H": 3, "N_eq": 2}


def metrics_markdown(runs: list[CourseRun]) -> str:
    """Table II: attention–foothold metrics, mean ± std over all touchdown events."""
    summary = metrics_summary(runs)
    header = ["Method", *(_METRIC_HEADERS[m] for m in METRIC_NAMES), "touchdowns"]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for label, per_metric in summary.items():
        cells = [_pm(*per_metric[m][:2], _METRIC_DIGITS[m]) for m in METRIC_NAMES]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {per_metric[METRIC_NAMES[0]][2]} |")
    return "\n".join(lines) + "\n"


def write_tables(runs: list[CourseRun], out_dir: str | Path, meta: dict | None = None) -> dict[str, Path]:
    """Write ``success.md``, ``attention.md``, ``success.csv`` (one row per run), ``attention.csv`` and
    ``results.json`` (summaries, per-run records and ``meta``, e.g. the protocol) under ``out_dir``.

    Returns the paths written, by name.
    """
    if not runs:
        raise ValueError("no course runs to write")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {name: out / name for name in
             ("success.md", "attention.md", "success.csv", "attention.csv", "results.json")}
    paths["success.md"].write_text(
        "Success rate (%), mean ± std over seeds\n\n" + success_markdown(runs)
        + "\nProgress past the start line in the first attempt (m of the 10 m course; robots' mean), "
          "mean ± std over seeds\n\n" + progress_markdown(runs))
    paths["attention.md"].write_text("Attention–foothold metrics over all touchdown events\n\n"
                                     + metrics_markdown(runs))
    causes = sorted({c for r in runs for c in r.failure_counts})
    with paths["success.csv"].open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["label", "course", "seed", "robots", "successes", "success_rate", "progress_m", *causes])
        for r in runs:
            w.writerow([r.label, r.course, r.seed, len(r.success), int(np.sum(r.success)),
                        f"{r.success_rate:.6f}", f"{r.mean_progress_m:.4f}",
                        *(r.failure_counts.get(c, 0) for c in causes)])
    metrics = metrics_summary(runs)
    with paths["attention.csv"].open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["label", "metric", "mean", "std", "events"])
        for label, per_metric in metrics.items():
            for m, (mean, std, n) in per_metric.items():
                w.writerow([label, m, f"{mean:.6f}", f"{std:.6f}", n])
    record = {
        "meta": meta or {},
        "success": {lab: {c: {"mean_pct": m, "std_pct": s, "seeds": n} for c, (m, s, n) in per.items()}
                    for lab, per in success_summary(runs).items()},
        "progress": {lab: {c: {"mean_m": m, "std_m": s, "seeds": n} for c, (m, s, n) in per.items()}
                     for lab, per in progress_summary(runs).items()},
        "attention": {lab: {k: {"mean": m, "std": s, "events": n} for k, (m, s, n) in per.items()}
                      for lab, per in metrics.items()},
        "runs": [{"label": r.label, "course": r.course, "seed": r.seed, "robots": len(r.success),
                  "successes": int(np.sum(r.success)), "progress_m": r.mean_progress_m,
                  "failure_counts": r.failure_counts,
                  "touchdowns": int(len(next(iter(r.metrics.values()), [])))} for r in runs],
    }
    paths["results.json"].write_text(strict_json(record))
    return paths
