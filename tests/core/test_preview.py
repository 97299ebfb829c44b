"""Previews: the filmstrip PNG and the GIF, with the foot-height strip under the poses."""

import os

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

import synth  # noqa: E402
from core.features import contact_joints  # noqa: E402
from core.motion import Motion  # noqa: E402
from core.preview import (SIDE_COLOURS, animation, filmstrip, filmstrip_figure, foot_strip, gif_delays,  # noqa: E402
                          prompt_title)
from core.rotations import axis_angle_to_matrix  # noqa: E402
from core.skeleton import to_tpose_rig  # noqa: E402

FPS = 30.0


@pytest.fixture(scope="module")
def rig():
    """The Bandai-shaped rig in metres, world-aligned: standing in its rest pose, the toe joints are
    6.7 cm and the ankles 11.1 cm above Y = 0."""
    return to_tpose_rig(synth.bandai_skeleton().scaled(0.01))[0]


def still(rig, frames, fps=FPS):
    """Rest-pose rotations and a root at the origin: both feet flat on the floor, never moving."""
    return np.broadcast_to(np.eye(3), (frames, rig.num_joints, 3, 3)).copy(), np.zeros((frames, 3))


def left_step(rig, frames=60, down=(20, 35)):
    """Standing on the right foot all along; the left leg is swung forward (its foot some 40 cm up)
    except in the frames ``down[0]`` to ``down[1] - 1``, where it stands flat and still."""
    rot, root = still(rig, frames)
    up = np.ones(frames, bool)
    up[down[0]:down[1]] = False
    rot[up, rig.index("UpperLeg_L")] = axis_angle_to_matrix(np.array([-1.0, 0.0, 0.0]))  # ~57 deg forward
    return Motion(rig, rot, root, FPS)


def test_contact_spans_are_the_frames_the_foot_is_planted(rig):
    s = foot_strip(left_step(rig, frames=60, down=(20, 35)))
    names = [rig.names[j] for j in s.joints]
    assert names == ["Foot_L", "Toes_L", "Foot_R", "Toes_R"]
    assert s.sides == (1, 1, -1, -1)
    assert s.spans == (((20, 35),), ((20, 35),), ((0, 60),), ((0, 60),))
    assert s.contacts.shape == (60, 4)
    expected = np.zeros(60, bool)
    expected[20:35] = True
    np.testing.assert_array_equal(s.contacts[:, 0], expected)
    np.testing.assert_array_equal(s.contacts[:, 3], True)
    np.testing.assert_allclose(s.contact_fraction(), [15 / 60, 15 / 60, 1.0, 1.0])


def test_heights_are_cm_above_one_floor_for_all_joints(rig):
    m = left_step(rig, frames=60, down=(20, 35))
    P = m.positions()
    s = foot_strip(m)
    toe_y = P[:, rig.index("Toes_R"), 1].min()
    assert s.floor == pytest.approx(toe_y)  # the lowest toe height of the clip
    assert "lowest toe" in s.floor_rule
    np.testing.assert_allclose(s.times, np.arange(60) / FPS)
    np.testing.assert_allclose(s.heights, 100 * (P[:, list(s.joints), 1] - toe_y), atol=1e-9)
    # planted: the toes at the floor, the ankles 4.4 cm over it, which is where they stand flat
    np.testing.assert_allclose(s.heights[25], [4.4, 0.0, 4.4, 0.0], atol=0.1)
    np.testing.assert_allclose(s.standing, [4.4, 0.0, 4.4, 0.0], atol=0.1)
    assert s.heights[5, 1] > 30  # the left toe, swung up
    # a floor given in metres: heights above it (then Y = 0, where the rest pose stands)
    g = foot_strip(m, floor=0.0)
    assert g.floor == 0.0 and "given" in g.floor_rule
    np.testing.assert_allclose(g.heights, 100 * P[:, list(s.joints), 1], atol=1e-9)
    with pytest.raises(ValueError):
        foot_strip(m, floor="ground")


def test_floating_sliding_and_shaking_feet_are_measured(rig):
    T = 60
    rot, root = still(rig, T)
    flat = foot_strip(Motion(rig, rot, root, FPS))
    np.testing.assert_allclose(flat.lift, 0.0, atol=1e-9)
    np.testing.assert_allclose(flat.slide, 0.0, atol=1e-9)
    np.testing.assert_allclose(flat.shake, 0.0, atol=1e-9)
    # the whole figure 2 cm over a floor given at Y = 4.7 cm: the toes float 2 cm
    floating = foot_strip(Motion(rig, rot, root, FPS), floor=0.067 - 0.02)
    np.testing.assert_allclose(floating.lift[[1, 3]], 2.0, atol=0.05)
    # drifting 10 cm sideways over the clip (0.17 m/s, slow enough to count as planted): slides 10 cm
    drift = root.copy()
    drift[:, 0] = np.linspace(0.0, 0.10, T)
    sliding = foot_strip(Motion(rig, rot, drift, FPS))
    assert sliding.spans == (((0, T),),) * 4
    np.testing.assert_allclose(sliding.slide, 10.0, atol=1e-6)
    # 5 cm out and back: slid 5 cm, though it ends where it began
    drift[:, 0] = 0.05 * np.sin(np.pi * np.arange(T) / (T - 1))
    np.testing.assert_allclose(foot_strip(Motion(rig, rot, drift, FPS)).slide, 5.0, atol=0.01)
    # +-2 mm of sideways jitter, frame by frame: 2/3 of it off a 3-frame moving average
    jitter = root.copy()
    jitter[:, 0] = 0.002 * (-1.0) ** np.arange(T)
    shaking = foot_strip(Motion(rig, rot, jitter, FPS))
    np.testing.assert_allclose(shaking.shake, 8 / 3, atol=1e-6)
    np.testing.assert_allclose(shaking.slide, 0.4, atol=1e-6)


def test_long_clips_are_downsampled_keeping_their_extremes(rig):
    T, fps = 3600, 60.0  # 60 s at 60 fps
    t = np.arange(T) / fps
    rot, root = still(rig, T)
    angle = 0.6 * np.clip(np.sin(2 * np.pi * t), 0, None)  # left leg up every other half second
    angle[1234] = 1.5  # one frame far up: a spike the downsampling must keep
    rot[:, rig.index("UpperLeg_L")] = axis_angle_to_matrix(np.stack([-angle, 0 * t, 0 * t], -1))
    m = Motion(rig, rot, root, fps)
    full = foot_strip(m, max_points=T)
    s = foot_strip(m, max_points=1200)
    assert len(full.times) == T
    assert len(s.times) <= 1200 and s.heights.shape == (len(s.times), 4)
    assert s.times[0] == 0.0 and s.times[-1] == pytest.approx((T - 1) / fps)
    assert np.all(np.diff(s.times) >= 0)
    np.testing.assert_allclose(s.heights.max(axis=0), full.heights.max(axis=0))
    np.testing.assert_allclose(s.heights.min(axis=0), full.heights.min(axis=0))
    assert s.spans == full.spans and s.contacts.shape == (T, 4)  # contacts: every frame
    # and the figure plots no more than that
    fig = filmstrip_figure(m, feet=True)
    try:
        lines = fig.preview_axes["heights"].get_lines()
        assert max(len(line.get_xdata()) for line in lines) <= 1200
    finally:
        plt.close(fig)


def test_filmstrip_has_the_strip_under_the_poses(rig, tmp_path):
    m = left_step(rig, frames=60, down=(20, 35))
    with_feet = filmstrip(m, tmp_path / "feet.png", frames=6, title="a step")
    without = filmstrip(m, tmp_path / "plain.png", frames=6, title="a step", feet=False)
    assert with_feet == str(tmp_path / "feet.png")
    assert sorted(os.listdir(tmp_path)) == ["feet.png", "plain.png"]  # no .part left
    w, h = Image.open(with_feet).size
    w0, h0 = Image.open(without).size
    assert w == w0 and h > h0 + 100

    fig = filmstrip_figure(m, frames=6, title="a step")
    try:
        ax = fig.preview_axes
        assert len(ax["poses"]) == 6 and len(fig.axes) == 6 + 1 + 3
        strip = fig.preview_strip
        assert strip.spans[0] == ((20, 35),)
        # the time axis spans the clip, with its ends under the first and the last pose's centres
        assert ax["heights"].get_xlim() == pytest.approx((0.0, 59 / FPS))
        boxes = [a.get_position() for a in ax["poses"]]
        hb, cb = ax["heights"].get_position(), ax["contacts"].get_position()
        assert hb.x0 == pytest.approx((boxes[0].x0 + boxes[0].x1) / 2)
        assert hb.x1 == pytest.approx((boxes[-1].x0 + boxes[-1].x1) / 2)
        assert (cb.x0, cb.x1) == pytest.approx((hb.x0, hb.x1))
        assert hb.y1 < min(b.y0 for b in boxes)  # under the poses
        # dotted ticks at the poses' times, on both strip axes
        picks = np.unique(np.linspace(0, 59, 6).round().astype(int)) / FPS
        for a in (ax["heights"], ax["contacts"]):
            marks = sorted(line.get_xdata()[0] for line in a.get_lines()
                           if len(set(line.get_xdata())) == 1 and line.get_linestyle() != "-")
            np.testing.assert_allclose(marks, picks)
        # the floor line under every pose, at the floor's height
        for a in ax["poses"]:
            flat = [line.get_ydata()[0] for line in a.get_lines() if len(set(line.get_ydata())) == 1
                    and len(line.get_xdata()) == 2 and tuple(line.get_xdata()) == (0, 1)]
            assert flat == pytest.approx([strip.floor])
        # left and right in different colours
        colours = {line.get_label(): line.get_color() for line in ax["heights"].get_lines()}
        assert colours["left foot"] != colours["right foot"] and colours["left toe"] != colours["right toe"]
        texts = " ".join(t.get_text() for t in ax["legend"].texts)
        assert "lowest toe" in texts
    finally:
        plt.close(fig)

    fig = filmstrip_figure(m, frames=6, feet=False)
    try:
        assert len(fig.axes) == 6 + 1 and fig.preview_strip is None
    finally:
        plt.close(fig)


def test_old_call_signatures_still_work(rig, tmp_path):
    m = left_step(rig, frames=40, down=(10, 20))
    assert filmstrip(m, str(tmp_path / "a.png")) == str(tmp_path / "a.png")
    assert filmstrip(m, tmp_path / "b.png", 4, "title") == str(tmp_path / "b.png")
    assert animation(m, str(tmp_path / "c.gif")) == str(tmp_path / "c.gif")
    assert animation(m, tmp_path / "d.gif", 10.0, 30, "title") == str(tmp_path / "d.gif")
    assert sorted(os.listdir(tmp_path)) == ["a.png", "b.png", "c.gif", "d.gif"]
    assert Image.open(tmp_path / "b.png").format == "PNG"


def test_gif_has_a_strip_with_a_moving_cursor(rig, tmp_path):
    m = left_step(rig, frames=45, down=(15, 30))
    path = animation(m, tmp_path / "feet.gif", max_fps=10.0)
    plain = animation(m, tmp_path / "plain.gif", max_fps=10.0, feet=False)
    gif, gif0 = Image.open(path), Image.open(plain)
    assert gif.n_frames == gif0.n_frames == 15
    assert gif.size[0] == gif0.size[0] and gif.size[1] > gif0.size[1] + 60
    strips = []
    for k in (3, 7, 14):
        gif.seek(k)
        rgb = np.asarray(gif.convert("RGB"))
        strips.append(rgb[-60:])
    # the strip's picture is the same but for the cursor, which moves right
    dark = [np.flatnonzero((s.sum(axis=-1) < 60).sum(axis=0) > 25) for s in strips]
    cursor = [np.setdiff1d(d, np.intersect1d(dark[0], np.intersect1d(dark[1], dark[2]))).mean() for d in dark]
    assert cursor[0] < cursor[1] < cursor[2]


def test_a_walk_from_the_tiny_dataset(tiny_dataset, tmp_path):
    clip = next(c for c in tiny_dataset.clips() if c.split == "train")
    m = tiny_dataset.motion(clip)
    s = foot_strip(m)
    assert s.joints == contact_joints(m.skeleton)
    assert s.heights[:, [1, 3]].min() == pytest.approx(0.0)  # the floor is the lowest toe height
    frac = s.contact_fraction()
    assert np.all((frac > 0) & (frac < 1)), frac  # the feet take turns
    path = filmstrip(m, tmp_path / "walk.png", title=clip.name)
    assert Image.open(path).size[1] > 300


def test_with_the_rigs_contact_rule_the_strip_marks_contacts_by_it(tiny_dataset):
    """The strip's planted frames are :func:`core.contacts.contact_mask`'s with the rig's calibration,
    on a floor at Y = 0, and its limits are the rule's."""
    from core.contacts import ContactRule, contact_mask

    clip = tiny_dataset.clips("train")[0]
    m = tiny_dataset.motion(clip)
    joints = contact_joints(m.skeleton)
    rule = ContactRule((0.14, 0.07, 0.14, 0.07), height=0.02, speed=0.25)
    strip = foot_strip(m, rule=rule)
    np.testing.assert_array_equal(strip.contacts, contact_mask(m.positions(), m.fps, joints, rule))
    assert strip.floor == 0.0 and (strip.contact_height, strip.contact_speed) == (0.02, 0.25)
    np.testing.assert_allclose(strip.standing, 100 * np.asarray(rule.rest))


def test_filmstrip_poses_do_not_all_show_the_same_moment_of_a_cycle():
    """Eight poses of a 7 s clip are 1 s apart: on a 1 s cycle they would all be the same pose."""
    from core.preview import dominant_period, pose_frames

    fps, T = 20.0, 141
    t = np.arange(T) / fps
    P = np.zeros((T, 3, 3))
    P[:, 1, 1] = 1.0 + 0.3 * np.sin(2 * np.pi * t / 1.0)  # a hand that rises and falls once a second
    P[:, 2, 0] = 0.2 * np.cos(2 * np.pi * t / 1.0)
    assert dominant_period(P, fps) == pytest.approx(1.0, abs=0.05)
    frames = pose_frames(P, 8, fps)
    assert len(frames) == 8 and frames[0] == 0 and frames[-1] <= T - 1
    phases = np.sort((frames / fps) % 1.0)
    assert np.diff(phases).min() > 0.08  # eight distinct moments, about 1/8 of the cycle apart
    # Motion that does not repeat, or does at a cycle the spacing does not fall on: evenly spaced.
    even = np.linspace(0, T - 1, 8).round().astype(int)
    drift = np.zeros((T, 3, 3))
    drift[:, 1, 1] = t ** 2
    assert dominant_period(drift, fps) is None
    np.testing.assert_array_equal(pose_frames(drift, 8, fps), even)
    P[:, 1, 1] = 1.0 + 0.3 * np.sin(2 * np.pi * t / 0.7)
    P[:, 2, 0] = 0.2 * np.cos(2 * np.pi * t / 0.7)
    np.testing.assert_array_equal(pose_frames(P, 8, fps), even)  # 1 s is 1.43 cycles of 0.7 s


def walk_along_z(rig, frames, fps=FPS):
    """The still rig carried 1 m along our +Z (its forward; Blender's -Y) and 0.3 m along +X."""
    rot, root = still(rig, frames, fps)
    root[:, 2] = np.linspace(0.0, 1.0, frames)
    root[:, 0] = np.linspace(0.0, 0.3, frames)
    return Motion(rig, rot, root, fps)


def gif_durations(path) -> list[int]:
    """Each picture's delay in ms, as a viewer reads it from the file."""
    gif = Image.open(path)
    out = []
    for k in range(gif.n_frames):
        gif.seek(k)
        out.append(gif.info["duration"])
    return out


def test_prompt_title_chains_the_prompts_with_their_lengths():
    from core.synthesis import Segment

    assert prompt_title([Segment("walk forward", 6.0), Segment("wave", 4.0)]) == "walk forward (6 s) → wave (4 s)"
    assert prompt_title([("a person jogs", 2.5)], seed=7) == "a person jogs (2.5 s) · seed 7"


def test_filmstrip_says_which_side_is_which_what_was_asked_and_its_units(rig):
    m = walk_along_z(rig, 60)
    title = prompt_title([("walk forward", 6.0), ("wave", 4.0)], seed=0)
    fig = filmstrip_figure(m, frames=4, title=title)
    try:
        ax = fig.preview_axes
        assert fig._suptitle.get_text() == "walk forward (6 s) → wave (4 s) · seed 0"
        # the poses' legend names the colours the bones are drawn in
        sides = {t.get_text(): h.get_color() for t, h in zip(ax["sides"].get_texts(), ax["sides"].legend_handles)}
        assert sides["left side"] == SIDE_COLOURS[1] and sides["right side"] == SIDE_COLOURS[-1]
        bone_colours = {line.get_color() for line in ax["poses"][0].get_lines()}
        assert {SIDE_COLOURS[1], SIDE_COLOURS[-1]} <= bone_colours
        # the strip's legend says left and right in words, in the colours of its lines
        strip_legend = ax["legend"].get_legend()
        labels = [t.get_text() for t in strip_legend.get_texts()]
        assert {"left foot", "left toe", "right foot", "right toe"} <= set(labels)
        lines = {line.get_label(): line.get_color() for line in ax["heights"].get_lines()}
        assert lines["left foot"] == SIDE_COLOURS[1] and lines["right toe"] == SIDE_COLOURS[-1]
        assert [t.get_text() for t in ax["contacts"].get_yticklabels()] == [
            "right toe", "right foot", "left toe", "left foot"]
        # Blender's axes and units: Z up in metres, the ground X / Y, time in seconds and frames
        assert ax["poses"][0].get_ylabel() == "Z (m)"
        assert (ax["top"].get_xlabel(), ax["top"].get_ylabel()) == ("X (m)", "Y (m)")
        assert "Z" in ax["heights"].get_ylabel() and "(cm)" in ax["heights"].get_ylabel()
        assert "floor: lowest toe, Z =" in " ".join(t.get_text() for t in ax["legend"].texts)
        # the top view is Blender's: our +Z forward is its -Y
        (path, *_) = ax["top"].get_lines()
        P = m.positions()
        np.testing.assert_allclose(path.get_xdata(), P[:, 0, 0])
        np.testing.assert_allclose(path.get_ydata(), -P[:, 0, 2])
        # each pose says its time and its frame number (the first frame is 1, as the batch bakes it)
        picks = np.unique(np.linspace(0, 59, 4).round().astype(int))
        assert [a.get_title() for a in ax["poses"]] == [f"{f / FPS:.2f} s · frame {f + 1}" for f in picks]
        fig.canvas.draw()
        assert all(t.get_text().endswith(" s") for t in ax["contacts"].get_xticklabels() if t.get_text())
        (frames,) = ax["contacts"].child_axes
        assert "frame" in frames.get_xlabel() and "30 fps" in frames.get_xlabel()
        # the frame axis is the time axis counted in frames: frame 1 at 0 s, frame 31 at 1 s
        to_px = ax["contacts"].transData.transform
        frame_ticks = {float(t.get_text()): t.get_position()[0] for t in frames.get_xticklabels() if t.get_text()}
        for frame, x in frame_ticks.items():
            assert frames.transData.transform([[x, 0]])[0, 0] == pytest.approx(
                to_px([[(frame - 1) / FPS, 0]])[0, 0], abs=0.5)
    finally:
        plt.close(fig)
    # a title too long for one line is wrapped, not cut
    long = prompt_title([("a person walks forward slowly, looking around", 6.0)] * 6)
    fig = filmstrip_figure(m, frames=3, title=long, feet=False)
    try:
        text = fig._suptitle.get_text()
        assert "\n" in text and text.replace("\n", " ") == long
    finally:
        plt.close(fig)


def test_gif_delays_add_up_to_the_motion_and_start_each_picture_on_time():
    delays = gif_delays(300, 30.0, 2)  # every 2nd frame of 10 s at 30 fps: 6.67 cs a picture
    assert len(delays) == 150 and sum(delays) == 1000 and set(delays) == {6, 7}
    starts = np.concatenate([[0], np.cumsum(delays)[:-1]])  # cs
    assert np.abs(starts - 100 * np.arange(0, 300, 2) / 30.0).max() <= 0.5
    assert gif_delays(200, 20.0, 2) == [10] * 100
    assert gif_delays(7, 30.0, 3) == [10, 10, 3]  # the last picture shows one frame


@pytest.mark.parametrize("fps, frames", [(30.0, 300), (20.0, 61), (24.0, 73), (60.0, 181), (30.0, 97),
                                         (25.0, 133), (60.0, 17)])
def test_gif_plays_as_long_as_the_motion(rig, tmp_path, fps, frames):
    """Was 9.00 s for 10 s at 30 fps (150 pictures of 60 ms: 66.7 ms truncated to whole centiseconds).
    17 frames at 60 fps would end on a picture of 1 cs (frame 16 alone), which the one before absorbs."""
    m = walk_along_z(rig, frames, fps)
    ms = gif_durations(animation(m, tmp_path / "m.gif", feet=False))
    assert abs(sum(ms) / 1000 - m.seconds) <= 0.01
    assert min(ms) >= 20  # viewers play a delay under 2 cs as 10 cs
    assert max(ms[:-1]) - min(ms[:-1]) <= 10  # an even pace: the delays differ by a centisecond at most
    assert len(ms) <= 15 * m.seconds + 1  # still at most max_fps pictures a second


def test_gif_has_the_prompt_over_it(rig, tmp_path):
    m = walk_along_z(rig, 20)
    plain = Image.open(animation(m, tmp_path / "plain.gif", feet=False))
    titled = Image.open(animation(m, tmp_path / "titled.gif", feet=False,
                                  title=prompt_title([("a person walks forward and then turns around", 6.0),
                                                      ("a person waves", 4.0)], 0)))
    assert titled.size[0] == plain.size[0] and titled.size[1] > plain.size[1]  # two lines of title


def test_cli_previews_carry_the_chain_of_prompts(tiny_generator, tmp_path, monkeypatch):
    """``python -m core generate`` titles both previews with the prompts, their lengths and the seed."""
    import core.preview
    from core import cli

    titles = {}
    monkeypatch.setattr(cli, "generator_from_args", lambda args: tiny_generator)
    monkeypatch.setattr(core.preview, "filmstrip", lambda motion, path, **kw: titles.setdefault(path, kw["title"]))
    monkeypatch.setattr(core.preview, "animation", lambda motion, path, **kw: titles.setdefault(path, kw["title"]))
    png, gif = str(tmp_path / "x.png"), str(tmp_path / "x.gif")
    assert cli.main(["generate", "--segment", "walk forward:2", "--segment", "wave:1.5", "--seed", "3",
                     "--out", str(tmp_path / "x.bvh"), "--preview", png, "--preview", gif]) == 0
    assert titles == {png: "walk forward (2 s) → wave (1.5 s) · seed 3",
                      gif: "walk forward (2 s) → wave (1.5 s) · seed 3"}
