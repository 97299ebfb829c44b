"""The length benchmark's helpers (benchmarks/length.py): where the scored window lies, the ratios
against 1x, the cost prediction and the window diagnostics."""

import numpy as np
import pytest

from benchmark_modules import load_benchmark

length = load_benchmark("length")


def test_window_position_counts_the_periods_before_the_window():
    at_1x = length.window_position(196, 196, 40.0)
    assert at_1x["periods_before_window"] == 0.0
    assert at_1x["after_first_period"] == pytest.approx(156 / 196)  # frames 40..195 repeat the first period
    at_3x = length.window_position(588, 196, 40.0)
    assert at_3x == {"periods_before_window": pytest.approx(392 / 40), "after_first_period": 1.0}
    assert length.window_position(196, 196, 300.0)["after_first_period"] == 0.0  # one period longer than it all
    assert length.window_position(100, 196, 40.0)["after_first_period"] == pytest.approx(60 / 100)  # shorter


def result(fid, r3):
    return {"metrics": {"fid": {"mean": fid}, "r_precision_top3": {"mean": r3}}}


def test_ratios_are_against_1x_or_the_smallest_multiple():
    out = length.ratios({1: result(2.0, 0.8), 3: result(3.0, 0.4)})
    assert out[1] == {"fid": 1.0, "r_precision_top3": 1.0}
    assert out[3] == {"fid": pytest.approx(1.5), "r_precision_top3": pytest.approx(0.5)}
    assert length.ratios({2: result(1.0, 0.5), 4: result(4.0, 0.5)})[4]["fid"] == pytest.approx(4.0)


def test_predict_scales_the_longest_measured_by_the_square_of_the_length():
    done = [{"frames": 100, "median_s": 1.0}, {"frames": 200, "median_s": 3.0}, {"frames": 400, "skipped": "x"}]
    assert length.predict(done, 800, "median_s") == pytest.approx(3.0 * 16)
    assert length.predict([], 800, "median_s") is None
    assert length.predict([{"frames": 100, "torch_peak_mb": None}], 200, "torch_peak_mb") is None


class FakeSampler:
    """A sampler call that costs ``fixed + n per_step`` seconds of "work" (counted, not slept)."""

    def __init__(self):
        self.calls = []

    def __call__(self, frames, n):
        self.calls.append((frames, n))
        return np.zeros((frames, 2))


def test_a_length_over_the_budget_is_timed_by_its_steps(monkeypatch):
    clock = {"t": 0.0}
    fake = FakeSampler()

    def step_fn(frames, n):  # 2 s fixed, 3 s a step
        clock["t"] += 2.0 + 3.0 * n
        return fake(frames, n)

    monkeypatch.setattr(length.time, "perf_counter", lambda: clock["t"])
    monkeypatch.setattr(length, "measured_call", lambda fn: (fn(), {"warmup_s": 5.0, "torch_peak_mb": 10.0,
                                                                    "python_peak_mb": 1.0})[1])
    full = []

    def fn(frames):  # the whole call: 2 + 50 * 3 s at 200 frames
        full.append(frames)
        clock["t"] += 2.0 + 50 * 3.0 * (frames / 200) ** 2

    out = length.time_row(fn, [10.0, 30.0], 20.0, repeats=1, budget=500.0, step_fn=step_fn, steps=50)
    assert full and set(full) == {200}  # only the short one was run whole
    short, long_ = out
    assert short["median_s"] == pytest.approx(152.0)
    assert long_["predicted_s"] == pytest.approx(152.0 * 9) and long_["predicted_s"] > 500
    assert long_["median_s"] == pytest.approx(2.0 + 50 * 3.0)  # a + n b from the 1- and 2-step calls
    assert long_["from_steps"]["per_step_s"] == pytest.approx(3.0)
    assert fake.calls == [(600, 1), (600, 1), (600, 2)]  # the profiled warm-up, then one call of each
    skipped = length.time_row(fn, [10.0, 30.0], 20.0, repeats=1, budget=500.0)[1]
    assert "skipped" in skipped and "median_s" not in skipped  # no step function: not run


def test_merge_keeps_other_rows_and_recomputes_the_time_ratios():
    a = {"metrics": {"fid": {"mean": 0.2}, "r_precision_top3": {"mean": 0.8}}}
    b = {"metrics": {"fid": {"mean": 0.4}, "r_precision_top3": {"mean": 0.6}}}
    old = {"quality": {"rows": {"ours-repeat": {"1": a}}, "ratios": {"ours-repeat": {"1": 1}}},
           "timing": {"rows": {"ours-repeat": [{"seconds": 10.0, "median_s": 2.0}]}, "ratio": {}},
           "summary": {"lines": ["stale"]}, "runs": [{"rows": ["ours-repeat"]}]}
    new = {"quality": {"rows": {"baseline": {"1": b}}, "ratios": {"baseline": {"1": 1}}},
           "timing": {"rows": {"baseline": [{"seconds": 10.0, "median_s": 8.0}]}, "ratio": {}},
           "runs": [{"rows": ["baseline"]}]}
    out = length.merged(old, new)
    assert out["quality"]["rows"] == {"ours-repeat": {"1": a}, "baseline": {"1": b}}
    assert set(out["timing"]["rows"]) == {"ours-repeat", "baseline"}
    assert out["timing"]["ratio"] == {"10": {"baseline/ours-repeat": 4.0}}
    assert "summary" not in out and [r["rows"] for r in out["runs"]] == [["ours-repeat"], ["baseline"]]
    m = {1: {"metrics": {"fid": {"mean": 0.2}, "r_precision_top3": {"mean": 0.8}}},
         3: {"metrics": {"fid": {"mean": 0.3}, "r_precision_top3": {"mean": 0.4}}}}
    first = {"quality": {"rows": {"baseline": {"1": m[1]}}}, "runs": []}
    later = {"quality": {"rows": {"baseline": {"3": m[3]}}, "ratios": {"baseline": {"3": "against 3x"}}}, "runs": []}
    both = length.merged(first, later)  # a run of 3x alone: its ratios are recomputed against the 1x kept
    assert both["quality"]["ratios"]["baseline"]["3"] == pytest.approx({"fid": 1.5, "r_precision_top3": 0.5})


def test_mean_records_averages_each_key_over_the_records_that_have_it():
    out = length.mean_records([{"a": 1.0, "b": 4.0}, {"a": 3.0}])
    assert out == {"a": 2.0, "b": 4.0, "motions": 2}


def test_window_diagnostics_of_a_steady_turn_in_place(tiny_dataset):
    ds = tiny_dataset
    s = ds.layout.slices
    f = np.repeat(ds.clips("train")[0].features[:1], 100, axis=0).copy()  # (100, D) one pose held
    f[:, s["yaw_velocity"]] = np.radians(1.0)  # a degree a frame
    f[:, s["root_velocity"]] = 0.0
    d = length.window_diagnostics(f, ds.skeleton, 20.0, 40)
    assert d["turn_window_deg"] == pytest.approx(39.0, abs=1e-3)  # 39 steps between the window's 40 frames
    assert d["turn_rate_window_deg_s"] == pytest.approx(20.0, abs=1e-3)
    assert d["turn_total_deg"] == pytest.approx(99.0, abs=1e-3)
    assert d["speed_window_m_s"] == pytest.approx(0.0, abs=1e-9)


def test_physics_summary_counts_the_cells_outside_the_real_range_per_row():
    def cell(median, p5=None, p95=None):
        return {"median": median, "p5": median if p5 is None else p5, "p95": median if p95 is None else p95}

    keys = [key for key, _, _ in length.PHYSICS_COLUMNS]
    real = {k: cell(1.0, 0.5, 1.5) for k in keys}
    real["drift_m_s"] = cell(0.5, 0.2, 0.8)  # a content that travels: drift has a two-sided range
    inside = {k: cell(real[k]["median"]) for k in keys}
    outside = {**inside, "skate_m_s": cell(3.0), "jerk": cell(9.0)}  # two cells above the real p95
    p = {"contents": {"walk": {"rows": {"real": real, "ours@1x": inside, "baseline@3x": outside}},
                      "run": {"rows": {"real": real, "ours@1x": inside, "baseline@3x": inside}}}}
    s = length.physics_summary(p)
    n = 2 * len(keys)
    assert s["real"]["flagged"] == 0 and s["ours@1x"] == {"flagged": 0, "cells": n, "skate_m_s": 1.0, "jerk": 1.0}
    assert s["baseline@3x"]["flagged"] == 2 and s["baseline@3x"]["skate_m_s"] == pytest.approx(2.0)
    assert length.physics_summary(None) == {} and any(
        line.startswith("physics baseline@3x: 2 of") for line in length.summary({"physics": p})["lines"])
