"""Follow a path: the path's checks and files, corners rounded, the root on the path facing along
it, the cycle chosen for the path's speed, and the CLI's --path."""

import json
import math
import re

import numpy as np
import pytest

import core.paths as paths
from core.errors import PathError
from core.paths import RootPath, distance_to_polyline, follow_path, read_path, rounded
from core.synthesis import SynthesisOptions


@pytest.mark.parametrize("points, times, message", [
    ([[0, 0]], None, "at least two distinct points"),
    ([[1, 1], [1, 1], [1, 1.0004]], None, "at least two distinct points"),
    ([[0, 0], [0, 0.3]], None, "needs at least 0.5 m"),
    ([[0, 0], [0, 2], [2, 2]], [0, 2, 2], "times must increase"),
    ([[0, 0], [0, 2]], [0, 1, 2], "one per point"),
    ([[0, 0], [0, float("nan")]], None, "finite"),
    ([0, 1, 2], None, "(x, z) pairs"),
    ([[0, 0], [0, 2], [0, 2]], [0, 1, 3], "cannot stand still"),
])
def test_bad_paths_are_refused_with_the_reason(points, times, message):
    with pytest.raises(PathError, match=re.escape(message)):
        RootPath(points, times)


def test_repeated_points_are_merged_and_times_start_at_zero():
    p = RootPath([[0, 0], [0, 0], [0, 3], [4, 3]], [2, 2, 5, 9])
    np.testing.assert_array_equal(p.points, [[0, 0], [0, 3], [4, 3]])
    np.testing.assert_array_equal(p.times, [0, 3, 7])
    assert p.length == pytest.approx(7.0)


def test_paths_are_read_from_csv_and_json(tmp_path):
    (tmp_path / "a.csv").write_text("x,z\n0,0\n0,4\n# a comment\n3,4\n")
    np.testing.assert_array_equal(read_path(tmp_path / "a.csv").points, [[0, 0], [0, 4], [3, 4]])
    (tmp_path / "t.csv").write_text("0,0,0\n0,4,4\n")
    np.testing.assert_array_equal(read_path(tmp_path / "t.csv").times, [0, 4])
    (tmp_path / "a.json").write_text(json.dumps({"points": [[0, 0], [2, 0]], "times": [1, 3]}))
    assert read_path(tmp_path / "a.json").times.tolist() == [0, 2]
    (tmp_path / "b.json").write_text(json.dumps([[0, 0], [0, 5]]))
    assert read_path(tmp_path / "b.json").length == 5
    (tmp_path / "bad.csv").write_text("0,0\n0,x\n")
    with pytest.raises(PathError, match=r"bad.csv, line 2: not numbers"):
        read_path(tmp_path / "bad.csv")
    (tmp_path / "bad.json").write_text('{"points": [[0, 0], [0, 5]')
    with pytest.raises(PathError, match=r"bad.json, line 1: not valid JSON"):
        read_path(tmp_path / "bad.json")
    (tmp_path / "one.csv").write_text("1,2\n")
    with pytest.raises(PathError, match="one.csv: a path needs at least two distinct points"):
        read_path(tmp_path / "one.csv")
    with pytest.raises(PathError, match="cannot read the path file"):
        read_path(tmp_path / "missing.csv")


def test_corners_are_rounded_to_the_radius_within_the_legs():
    pts = np.array([[0, 0], [0, 10], [10, 10]], float)
    r = 2.0
    arc = rounded(pts, r)
    d = np.linalg.norm(arc - np.array([r, 10 - r]), axis=1)  # the arc's centre
    on_arc = (arc[:, 0] > 1e-9) & (arc[:, 1] < 10 - 1e-9)
    np.testing.assert_allclose(d[on_arc], r, atol=1e-9)
    assert distance_to_polyline(arc, pts).max() == pytest.approx(r * (1 - 1 / math.sqrt(2)), abs=0.03)
    short = rounded(np.array([[0, 0], [0, 1], [1, 1]], float), 5.0)  # legs too short: half of each
    assert distance_to_polyline(short, np.array([[0, 0], [0, 1], [1, 1]], float)).max() < 0.5 * (1 - 1 / math.sqrt(2)) + 0.01


@pytest.fixture
def walking(tiny_generator, monkeypatch):
    """The tiny random model, its locomotion said to go 1 m/s at its cycle and as 1 / cycle."""
    monkeypatch.setattr(paths, "decoded_speed", lambda gen, prompt, cycle, seed, guidance=None: 1.3 / cycle)
    monkeypatch.setattr(tiny_generator, "predicted_cycle", lambda prompts: np.full(len(prompts), 1.3))
    return tiny_generator


def test_the_root_follows_a_90_degree_corner_facing_along_the_path(walking):
    path = RootPath([[0, 0], [0, 6], [5, 6]])
    res = follow_path(walking, "a person walks", path, SynthesisOptions(fps=20.0))
    r = 1.0 / math.radians(45.0)  # 1 m/s at 45 deg/s
    assert res.deviation_m["worst"] < r * (1 - 1 / math.sqrt(2)) + 0.05  # off the path only at the rounded corner
    assert res.deviation_m["mean"] < 0.15
    root = res.motion.root_positions
    np.testing.assert_allclose(root[0, [0, 2]], [0, 0], atol=0.05)
    np.testing.assert_allclose(root[-1, [0, 2]], [5, 6], atol=0.05)
    rounded_m = float(np.linalg.norm(np.diff(res.followed, axis=0), axis=1).sum())
    assert rounded_m < path.length and res.motion.seconds == pytest.approx(rounded_m / 1.0, rel=0.02)  # at 1 m/s
    # facing along the path: +Z first, +X after the corner (the body's sway about its line aside)
    yaw = np.degrees(np.unwrap(res.steered.heading()))
    n = len(yaw)
    assert abs(np.median(yaw[: n // 4])) < 15 and abs(np.median(yaw[-n // 4:]) - 90) < 15


def test_with_times_the_cycle_is_chosen_for_the_speed(walking):
    path = RootPath([[0, 0], [0, 4], [0, 8]], [0, 4, 6])  # 1 m/s, then 2 m/s
    res = follow_path(walking, "a person walks", path, SynthesisOptions(fps=20.0))
    assert [round(s["target_m_s"], 2) for s in res.segments] == [1.0, 2.0]
    assert [round(s["cycle_s"], 2) for s in res.segments] == [1.3, 0.65]  # 1.3 / cycle m/s
    assert res.motion.seconds == pytest.approx(6.0, abs=0.1)
    np.testing.assert_allclose(res.motion.root_positions[-1, [0, 2]], [0, 8], atol=0.05)


def test_a_prompt_that_does_not_travel_gets_a_clear_error(tiny_generator, monkeypatch):
    monkeypatch.setattr(paths, "decoded_speed", lambda *a, **k: 0.02)
    with pytest.raises(PathError, match="does not travel"):
        follow_path(tiny_generator, "a person waves", RootPath([[0, 0], [0, 4]]))


def test_generate_follows_a_path_file_and_refuses_what_it_cannot(tmp_path, capsys):
    from core.cli import main

    (tmp_path / "p.csv").write_text("0,0\n0,0\n")
    out = tmp_path / "walk.bvh"
    assert main(["generate", "a person walks", "--path", str(tmp_path / "p.csv"), "--out", str(out)]) != 0
    assert "at least two distinct points" in capsys.readouterr().err and not out.exists()
    (tmp_path / "p.csv").write_text("0,0\n0,4\n")
    assert main(["generate", "--segment", "walk:3", "--segment", "run:3", "--path", str(tmp_path / "p.csv"),
                 "--out", str(out)]) != 0
    assert "one prompt" in capsys.readouterr().err and not out.exists()
    assert main(["generate", "a person walks", "--seconds", "5", "--path", str(tmp_path / "p.csv"),
                 "--out", str(out)]) != 0
    assert "leave out --seconds" in capsys.readouterr().err and not out.exists()


def test_in_a_chain_the_segments_around_a_path_lead_into_it_and_go_on_from_it(walking):
    from core.paths import PathSynthesis
    from core.synthesis import Segment

    path = RootPath([[3, 2], [3, 7], [6, 7]])
    run = PathSynthesis(walking, [Segment("a person waves", 3.0), Segment("a person walks", 1.0),
                                  Segment("a person bows", 2.0)], [None, path, None], SynthesisOptions(fps=20.0))
    list(run.run())
    motion, segs = run.result.motion, run.result.segments
    root = motion.root_positions
    a, b = segs[1]["start_frame"], segs[2]["start_frame"]
    assert run.report[0] is None and run.report[2] is None
    assert run.report[1].deviation_m["mean"] < 0.15
    np.testing.assert_allclose(root[a, [0, 2]], [3, 2], atol=0.05)  # the path's start
    np.testing.assert_allclose(root[b - 1, [0, 2]], [6, 7], atol=0.06)  # and its end
    steps = np.linalg.norm(np.diff(root[:, [0, 2]], axis=0), axis=1)
    raw_steps = np.linalg.norm(np.diff(run.result.raw_motion.root_positions[:, [0, 2]], axis=0), axis=1)
    for join in (a, b):  # no jump where the path begins and ends: a step like the decoder's own there
        assert steps[join - 1] < 3 * max(raw_steps[join - 2: join + 1].max(), 1.0 / 20.0)
    assert motion.num_frames == 20 * 5 + segs[1]["frames"]
    with pytest.raises(PathError, match="repeat mode and does not loop"):
        PathSynthesis(walking, [Segment("a person walks", 4.0, loop=True)], [path])
    with pytest.raises(PathError, match="no segment has a path"):
        PathSynthesis(walking, [Segment("a person walks", 4.0)], [None])


def test_with_times_a_sample_that_walks_at_the_path_s_speed_is_picked(tiny_generator, monkeypatch):
    """The request's own sample shuffles at 0.55 m/s whatever its cadence (as a slow real walk
    does); the others walk 1.3 m/s at the 1.3 s cycle, as 1 / cycle.  A 1.1 m/s path walks one of those."""
    from core.synthesis import SynthesisOptions as Options

    def speed(gen, prompt, cycle, seed, guidance=None):
        return 0.55 if seed == 5 else 1.3 / cycle

    monkeypatch.setattr(paths, "decoded_speed", speed)
    monkeypatch.setattr(tiny_generator, "predicted_cycle", lambda prompts: np.full(len(prompts), 1.3))
    used = []
    latents = tiny_generator.latents

    def recording(prompts, seeds, **kw):
        used.extend(seeds)
        return latents(prompts, seeds, **kw)

    monkeypatch.setattr(tiny_generator, "latents", recording)
    path = RootPath([[0, 0], [0, 5.5]], [0, 5])  # 1.1 m/s
    res = follow_path(tiny_generator, "a person walks", path, Options(fps=20.0, seed=5))
    (stretch,) = res.segments
    assert stretch["seed"] != 5 and stretch["decoded_m_s"] == pytest.approx(1.1, rel=0.02)
    assert stretch["cycle_s"] == pytest.approx(1.3 / 1.1, rel=0.02)
    assert used == [stretch["seed"]]  # the sample the plan measured is the one played
    # without times the request's own sample is walked at its own speed
    used.clear()
    res = follow_path(tiny_generator, "a person walks", RootPath([[0, 0], [0, 5.5]]), Options(fps=20.0, seed=5))
    assert used == [5] and res.segments[0]["decoded_m_s"] == pytest.approx(0.55)


def _turn_reading(gen, monkeypatch, turning: dict[str, float]):
    """The travel head reads ``turning[prompt]`` deg/s (signed, left positive) and straight otherwise."""
    def predicted(prompts):
        out = np.zeros((len(prompts), 4))
        for k, p in enumerate(prompts):
            out[k, 0] = out[k, 3] = math.radians(turning.get(p, 0.0))
            out[k, 3] = abs(out[k, 3])
        return out

    monkeypatch.setattr(gen, "predicted_travel", predicted)


def test_a_corner_is_walked_in_the_prompt_s_turning_gait_and_stays_on_the_path(walking, monkeypatch):
    _turn_reading(walking, monkeypatch, {"a person walks, turning left": 25.0, "a person walks, turning right": -25.0})
    path = RootPath([[0, 0], [0, 6], [-5, 6], [-5, 12]])  # a right turn, then a left one
    res = follow_path(walking, "a person walks", path, SynthesisOptions(fps=20.0))
    r = 1.0 / math.radians(45.0)
    kinds = [(p["prompt"], p["corner"]) for p in res.pieces]
    assert kinds == [("a person walks", False), ("a person walks, turning right", True), ("a person walks", False),
                     ("a person walks, turning left", True), ("a person walks", False)]
    corner = [p for p in res.pieces if p["corner"]]
    assert all(p["path_m"] == pytest.approx(r * math.pi / 2, rel=0.05) for p in corner)
    played = [s["prompt"] for s in res.synthesis.synthesis.result.segments]
    assert played == [k[0] for k in kinds]  # the pieces are what the synthesizer played, in order
    assert res.deviation_m["worst"] < r * (1 - 1 / math.sqrt(2)) + 0.05
    np.testing.assert_allclose(res.motion.root_positions[-1, [0, 2]], [-5, 12], atol=0.05)
    assert res.motion.seconds == pytest.approx(sum(p["path_m"] for p in res.pieces) / 1.0, rel=0.02)  # at 1 m/s

    straight = follow_path(walking, "a person walks", path, SynthesisOptions(fps=20.0), corner_gait=False)
    assert [p["corner"] for p in straight.pieces] == [False]


def test_corners_keep_the_straight_gait_where_the_model_has_no_turn_for_them(walking, monkeypatch):
    path = RootPath([[0, 0], [0, 6], [5, 6]])
    _turn_reading(walking, monkeypatch, {})  # no variant reads as a turn
    assert not any(p["corner"] for p in follow_path(walking, "a person walks", path).pieces)
    # a prompt that turns already keeps its own gait
    _turn_reading(walking, monkeypatch, {"a person turns left while walking": 25.0,
                                         "a person turns left while walking, turning left": 30.0})
    assert not any(p["corner"] for p in follow_path(walking, "a person turns left while walking", path).pieces)
    # a corner too short to show a turning gait: a 90 degree corner between 1 m legs
    _turn_reading(walking, monkeypatch, {"a person walks, turning left": 25.0})
    short = follow_path(walking, "a person walks", RootPath([[0, 0], [0, 1], [-1, 1]]))
    assert not any(p["corner"] for p in short.pieces)
