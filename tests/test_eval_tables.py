import csv
import json

import numpy as np
import pytest

from glad_rl.eval.attention_metrics import METRIC_NAMES
from glad_rl.eval.tables import CourseRun, metrics_summary, progress_summary, success_summary, write_tables


def _runs():
    runs = []
    for seed, (sa, sb) in enumerate([(0.5, 1.0), (1.0, 0.75)]):
        runs.append(CourseRun("glad", "a", seed, np.arange(4) < 4 * sa, {"fell": int(4 - 4 * sa)},
                              {m: np.full(3, float(seed)) for m in METRIC_NAMES},
                              progress_m=np.array([10.0, 10.0, 2.0, 4.0]) - seed))
        runs.append(CourseRun("glad", "b", seed, np.arange(4) < 4 * sb))
        runs.append(CourseRun("glad_no_local", "a", seed, np.zeros(4, bool), {"time_limit": 4}))
    return runs


def test_summaries():
    s = success_summary(_runs())
    mean, std, n = s["glad"]["a"]
    assert (mean, n) == (75.0, 2) and std == pytest.approx(np.std([50, 100], ddof=1))
    assert s["glad_no_local"]["a"] == (0.0, 0.0, 2)
    assert "b" not in s["glad_no_local"]
    # progress: the robots' mean per seed (6.5 m, then 5.5 m), then mean and std over the two seeds
    p = progress_summary(_runs())
    assert p["glad"]["a"] == pytest.approx((6.0, np.std([6.5, 5.5], ddof=1), 2))
    assert "b" not in p["glad"] and "glad_no_local" not in p  # runs without a progress record
    m = metrics_summary(_runs())
    assert set(m) == {"glad"}  # no attention for the other label
    assert m["glad"]["H"] == (0.5, 0.5, 6)  # pooled over seeds: three 0s and three 1s


def test_write_tables(tmp_path):
    paths = write_tables(_runs(), tmp_path, meta={"time_limit_s": {"a": 20.0}})
    md = paths["success.md"].read_text()
    assert "| glad | 75.00 ± 35.36 | 87.50 ± 17.68 |" in md
    assert "| glad_no_local | 0.00 ± 0.00 | – |" in md
    assert "| glad | 6.00 ± 0.71 | – |" in md.split("Progress past the start line")[1]
    assert "| glad | 0.500 ± 0.500" in paths["attention.md"].read_text()
    rows = list(csv.DictReader(paths["success.csv"].open()))
    assert len(rows) == 6 and rows[0]["successes"] == "2" and rows[0]["fell"] == "2"
    assert rows[0]["progress_m"] == "6.5000" and rows[1]["progress_m"] == "nan"
    data = json.loads(paths["results.json"].read_text())
    assert data["success"]["glad"]["b"]["mean_pct"] == 87.5
    assert data["progress"]["glad"]["a"]["mean_m"] == 6.0 and data["runs"][0]["progress_m"] == 6.5
    assert data["runs"][1]["progress_m"] is None  # not recorded: null, never NaN
    assert data["meta"]["time_limit_s"]["a"] == 20.0
    assert data["runs"][0]["touchdowns"] == 3
    with pytest.raises(ValueError, match="no course runs"):
        write_tables([], tmp_path)


def test_results_json_is_valid_json_when_a_mean_is_over_nothing(tmp_path):
    """A run without robots has no success rate (NaN): results.json says null, never a bare NaN."""
    runs = [*_runs(), CourseRun("empty", "a", 0, np.zeros(0, bool))]
    paths = write_tables(runs, tmp_path)
    data = json.loads(paths["results.json"].read_text(),
                      parse_constant=lambda c: pytest.fail(f"results.json holds a bare {c}"))
    assert data["success"]["empty"]["a"]["mean_pct"] is None
    assert data["success"]["glad"]["a"]["mean_pct"] == 75.0


def test_strict_json_turns_every_non_finite_float_into_null():
    from glad_rl.eval.tables import strict_json

    text = strict_json({"a": float("nan"), "b": [1.0, float("inf"), np.float64("nan")], "c": (2, "x")})
    assert json.loads(text) == {"a": None, "b": [1.0, None, None], "c": [2, "x"]}
