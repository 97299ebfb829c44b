"""The phase synthesizer: lengths, loops, transitions, frame rates, determinism, bad requests."""


import numpy as np
import pytest
import torch

from core.errors import PromptError, SynthesisError
from core.features import layout_for
from core.motion import Motion
from core.synthesis import CONTINUE_POSE_WEIGHT, SWITCH_POSE_WEIGHT, Segment, Synthesis, SynthesisOptions, density, generate


@pytest.fixture(scope="module")
def gen(tiny_generator):
    return tiny_generator


def rotations(result):
    return result.features[:, layout_for(result.motion.skeleton).slices["rotations"]]


def spy_latents(gen, monkeypatch):
    """Record every ``gen.latents`` call: its prompts, ``pose`` and ``pose_weight``, and the ``z`` it returned."""
    calls = []
    real = gen.latents

    def latents(prompts, seeds, *args, **kw):
        z, cyc = real(prompts, seeds, *args, **kw)
        pose = kw.get("pose")
        calls.append({"prompts": list(prompts), "pose": None if pose is None else pose.clone(),
                      "pose_weight": kw.get("pose_weight", 1.0), "z": z.clone()})
        return z, cyc

    monkeypatch.setattr(gen, "latents", latents)
    return calls


def check_chained(gen, result, calls, start=None, past=24):
    """Piece 1 was sampled from ``start``; every later one from the last frame of the piece before, played alone.

    That frame is decoded here independently of the synthesizer: the previous piece's latents
    (as sampled) repeated from its own ``k = 0`` over its frames and ``past`` frames beyond, the
    frame at its end taken.
    """
    pieces = result.pieces
    assert len(calls) == len(pieces) and all(len(c["prompts"]) == 1 for c in calls)
    for c, p in zip(calls, pieces):
        torch.testing.assert_close(c["z"][0], p.z, atol=0, rtol=0)  # the pieces are what was sampled
    if start is None:
        assert calls[0]["pose"] is None
    else:
        np.testing.assert_allclose(calls[0]["pose"].numpy(), np.asarray(start, np.float32)[None], atol=0)
    for j in range(1, len(pieces)):
        prev, pose = pieces[j - 1], calls[j]["pose"]
        assert pose is not None and pose.shape == (1, gen.autoencoder.feature_dim), f"piece {j}"
        end = int(prev.frames)
        assert end == prev.frames and pieces[j].start == pytest.approx(prev.start + prev.frames)
        alone = gen.decode(prev.z[None], np.array([prev.cycle / gen.fps]), end + 1 + past)[0, end]
        torch.testing.assert_close(pose[0], alone, atol=1e-5, rtol=0, msg=lambda m: f"piece {j}: {m}")
        # The pose holds at the continue weight within a prompt and at the switch weight where it changes.
        switch = result.segments[prev.segment]["prompt"] != result.segments[pieces[j].segment]["prompt"]
        assert calls[j]["pose_weight"] == (SWITCH_POSE_WEIGHT if switch else CONTINUE_POSE_WEIGHT)


@pytest.mark.parametrize("seconds, fps, frames", [(1 / 30, 30, 1), (2.5, 24, 60), (2.5, 29.97, 75),
                                                  (1.37, 60, 82), (3.0, 25, 75), (2.0, 20, 40)])
def test_frame_counts(gen, seconds, fps, frames):
    r = generate([("a person walks forward", seconds)], SynthesisOptions(fps=fps), gen)
    assert r.motion.num_frames == frames and r.features.shape == (frames, 257) and r.motion.fps == fps
    assert np.isfinite(r.motion.positions()).all()


def test_density():
    assert density(20, 20) == (1, True) and density(20, 60) == (3, True) and density(20, 24) == (6, True)
    assert density(20, 25) == (5, True) and density(20, 30) == (3, True) and density(20, 15) == (3, True)
    assert density(20, 29.97) == (12, False)


def test_phase_interpolation_interleaves_base_rate_decodes(gen):
    """At 60 fps every third frame is the 20 fps frame: the dense signal sets are decoded at base rate."""
    seg = [Segment("a person jogs", 2.0, cycle=0.7)]
    base = generate(seg, SynthesisOptions(fps=20, seed=4), gen)
    up = generate(seg, SynthesisOptions(fps=60, seed=4), gen)
    np.testing.assert_allclose(rotations(up)[::3], rotations(base), atol=1e-5)
    # The root covers the same ground at either rate (up to the integration step: under 1 cm in 2 m).
    np.testing.assert_allclose(up.motion.root_positions[::3][:, [0, 2]], base.motion.root_positions[:, [0, 2]],
                               atol=1e-2)


def test_repetition_lengths_not_divisible_by_the_cycle(gen):
    r = generate([Segment("a person walks forward", 3.3, cycle=0.7)], SynthesisOptions(fps=20, seed=1), gen)
    rot = rotations(r)
    np.testing.assert_allclose(rot[:36], rot[14:50], atol=1e-5)  # 14 frames a period, k running past 1
    assert r.segments[0]["periods"] == pytest.approx(3.3 / 0.7) and r.segments[0]["pieces"] == 1


def test_loop_seam_is_an_ordinary_frame_step(gen):
    one = generate([Segment("a person waves", 3.0, loop=True, cycle=1.1)], SynthesisOptions(fps=30, seed=2), gen)
    two = generate([Segment("a person waves", 6.0, loop=True, cycle=1.0)], SynthesisOptions(fps=30, seed=2), gen)
    assert one.segments[0]["cycle_s"] == pytest.approx(1.0)  # snapped so 3 periods fill the loop
    a, b = rotations(one), rotations(two)
    np.testing.assert_allclose(a, b[:90], atol=1e-5)
    np.testing.assert_allclose(b[:90], b[90:], atol=1e-5)  # the frame after the last is the first
    seam = np.abs(a[0] - a[-1]).max()
    steps = np.abs(np.diff(a, axis=0)).max(axis=1)
    assert seam <= steps.max() + 1e-6


def test_transition_keeps_the_root_continuous(gen, monkeypatch):
    calls = spy_latents(gen, monkeypatch)
    r = generate([("a person walks forward", 2.0), ("a person waves", 2.0), ("a person jumps", 1.5)],
                 SynthesisOptions(fps=30, seed=3), gen)
    steps = np.linalg.norm(np.diff(r.motion.root_positions, axis=0), axis=1)
    joins = [s["start_frame"] for s in r.segments[1:]]
    assert joins == [60, 120] and [s["frames"] for s in r.segments] == [60, 60, 45]
    others = np.delete(steps, [j - 1 for j in joins])
    for j in joins:
        assert steps[j - 1] <= 1.5 * others.max() + 1e-6
    # Each later piece was sampled from the pose the previous one ends in.
    assert len(r.pieces) == 3
    check_chained(gen, r, calls)


def test_generate_mode_samples_each_period(gen, monkeypatch):
    calls = spy_latents(gen, monkeypatch)
    r = generate([Segment("a person walks forward", 2.0, mode="generate", cycle=0.6)], SynthesisOptions(fps=20), gen)
    assert r.segments[0]["pieces"] == 4 and r.motion.num_frames == 40
    # 12 base frames a period: three whole periods and the 4 frames left, each a new sample
    # from the pose the period before ends in.
    assert [(p.start, p.frames, p.cycle) for p in r.pieces] == [(0, 12, 12), (12, 12, 12), (24, 12, 12), (36, 4, 12)]
    assert len({c["z"].numpy().tobytes() for c in calls}) == 4
    check_chained(gen, r, calls)


def test_a_start_pose_conditions_the_first_piece_and_the_chain_goes_on(gen, tiny_dataset, monkeypatch):
    calls = spy_latents(gen, monkeypatch)
    start = np.array(tiny_dataset.clips("train")[0].features[5])
    r = generate([("a person walks forward", 1.0), Segment("a person waves", 1.2, mode="generate", cycle=0.5)],
                 SynthesisOptions(fps=24, seed=5, start_pose=start), gen)
    assert len(r.pieces) == 1 + 3
    check_chained(gen, r, calls, start=start)


def test_same_seed_same_motion(gen):
    req = [("a person walks forward", 1.5), ("a person turns left", 1.0)]
    a = generate(req, SynthesisOptions(fps=24, seed=7), gen)
    b = generate(req, SynthesisOptions(fps=24, seed=7), gen)
    c = generate(req, SynthesisOptions(fps=24, seed=8), gen)
    np.testing.assert_array_equal(a.features, b.features)
    assert not np.allclose(a.features, c.features)


def test_start_pose_conditions_the_first_piece(gen, tiny_dataset):
    clip = tiny_dataset.clips("train")[0]
    start = tiny_dataset.motion(clip)
    r = generate([("a person walks forward", 1.0)], SynthesisOptions(fps=20, seed=0, start_pose=start), gen)
    free = generate([("a person walks forward", 1.0)], SynthesisOptions(fps=20, seed=0), gen)
    assert not np.allclose(r.features, free.features)
    with pytest.raises(SynthesisError, match="start pose"):
        generate([("a person walks forward", 1.0)], SynthesisOptions(start_pose=np.zeros(5)), gen)


def test_progress_is_reported(gen):
    run = Synthesis(gen, [("a person walks forward", 1.0), ("a person waves", 1.0)], SynthesisOptions(fps=30))
    steps = list(run.run())
    assert steps[0] == (0, 3) and steps[-1] == (3, 3) and run.result is not None


@pytest.mark.parametrize("segments, fps, message", [
    ([], 30, "no segments"),
    ([("a person walks", 0)], 30, "more than 0 seconds"),
    ([("a person walks", -2)], 30, "more than 0 seconds"),
    ([("a person walks", float("nan"))], 30, "more than 0 seconds"),
    ([("a person walks", 1800), ("a person waves", 1900)], 30, "an hour"),
    ([("a person walks", 2)], 0, "frame rate"),
    ([("a person walks", 2)], 1000, "frame rate"),
    ([("a person walks", 0.001)], 30, "less than one frame"),
    ([("a person walks", 2, "dance")], 30, "mode"),
    ([("a person walks", 2, "generate", True)], 30, "needs mode 'repeat'"),
    ([("a person walks", 2, "repeat", False, 0.01)], 30, "cycle"),
])
def test_bad_requests_fail_before_any_work(gen, segments, fps, message):
    with pytest.raises(SynthesisError, match=message):
        Synthesis(gen, segments, SynthesisOptions(fps=fps))


def test_an_empty_prompt_in_a_list_is_refused(gen):
    with pytest.raises(PromptError):
        Synthesis(gen, [("a person walks", 2), ("  ", 2)], SynthesisOptions(fps=30))


def test_cli_generate_writes_bvh_npz_and_previews(gen, tmp_path, monkeypatch, capsys):
    from core.bvh import read_bvh
    from core.cli import main as cli_main
    from core.generator import PhaseGenerator
    from core.motion import Motion

    monkeypatch.setattr(PhaseGenerator, "shipped", classmethod(lambda cls, *a, **k: gen))
    out = tmp_path / "walk.bvh"
    args = ["generate", "a person walks forward", "--seconds", "2.5", "--fps", "24", "--out", str(out),
            "--preview", str(tmp_path / "walk.png"), "--preview", str(tmp_path / "walk.gif"), "--seed", "3"]
    assert cli_main(args) == 0
    bvh = read_bvh(out)
    assert bvh.values.shape[0] == 60 and abs(bvh.frame_time - 1 / 24) < 1e-9
    back = Motion.read(out)
    assert back.num_frames == 60 and back.fps == 24
    assert (tmp_path / "walk.png").stat().st_size > 1000 and (tmp_path / "walk.gif").read_bytes()[:3] == b"GIF"
    npz = tmp_path / "chain.npz"
    assert cli_main(["generate", "--segment", "walk forward:1.5", "--segment", "wave both hands:1",
                     "--fps", "30", "--out", str(npz)]) == 0
    m = Motion.load_npz(npz)
    assert m.num_frames == 75
    printed = capsys.readouterr().out
    assert "'walk forward'" in printed and "'wave both hands'" in printed
    for bad, message in [(["generate", "--out", str(tmp_path / "x.bvh")], "give a prompt"),
                         (["generate", "walk", "--out", str(tmp_path / "x.txt")], "file type"),
                         (["generate", "walk", "--seconds", "0", "--out", str(tmp_path / "x.bvh")], "more than 0"),
                         (["generate", "walk", "--fps", "0", "--out", str(tmp_path / "x.bvh")], "frame rate"),
                         (["generate", "--segment", "walk:2", "--segment", "wave:x", "--out",
                           str(tmp_path / "x.bvh")], "PROMPT:SECONDS"),
                         (["generate", "--segment", "walk:2", "--segment", "wave:2", "--loop", "--out",
                           str(tmp_path / "x.bvh")], "loop")]:
        assert cli_main(bad) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "x.bvh").exists()


def test_join_pose_choices(gen, tiny_dataset):
    req = [("a person walks forward", 1.0), ("a person waves", 1.0)]
    last = generate(req, SynthesisOptions(fps=20, seed=1), gen)
    none = generate(req, SynthesisOptions(fps=20, seed=1, join_pose="none"), gen)
    poses = np.concatenate([c.features[:3] for c in tiny_dataset.clips("train")[:4]])
    rand = generate(req, SynthesisOptions(fps=20, seed=1, join_pose=poses), gen)
    np.testing.assert_allclose(last.features[:5], none.features[:5], atol=1e-6)  # before the blend reaches
    assert not np.allclose(last.features[-10:], none.features[-10:])
    assert not np.allclose(rand.features[-10:], none.features[-10:])
    with pytest.raises(SynthesisError, match="join_pose"):
        Synthesis(gen, req, SynthesisOptions(join_pose="previous"))
    with pytest.raises(SynthesisError, match="join poses"):
        Synthesis(gen, req, SynthesisOptions(join_pose=np.zeros((3, 4))))


def test_switch_pose_weight_acts_only_where_the_prompt_changes(gen):
    chain = [("a person walks forward", 1.0), ("a person waves", 1.0)]
    full = generate(chain, SynthesisOptions(fps=20, seed=1, switch_pose_weight=1.0), gen)
    free = generate(chain, SynthesisOptions(fps=20, seed=1, switch_pose_weight=0.0), gen)
    none = generate(chain, SynthesisOptions(fps=20, seed=1, join_pose="none"), gen)
    np.testing.assert_allclose(free.features, none.features, atol=1e-5)  # weight 0: the pose does not count
    assert not np.allclose(full.features[-10:], free.features[-10:])
    # Same prompt (a repeated segment, or generate mode's periods): always the full pose.
    same = [("a person walks forward", 1.0), ("  A person walks  forward", 1.0)]
    a = generate(same, SynthesisOptions(fps=20, seed=1, switch_pose_weight=1.0), gen)
    b = generate(same, SynthesisOptions(fps=20, seed=1, switch_pose_weight=0.0), gen)
    np.testing.assert_allclose(a.features, b.features, atol=0)
    periods = [Segment("a person walks forward", 2.0, "generate", cycle=0.5)]
    np.testing.assert_allclose(
        generate(periods, SynthesisOptions(fps=20, seed=2, switch_pose_weight=0.0), gen).features,
        generate(periods, SynthesisOptions(fps=20, seed=2), gen).features, atol=0)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(SynthesisError, match="switch_pose_weight"):
            Synthesis(gen, chain, SynthesisOptions(switch_pose_weight=bad))


def test_continue_pose_weight_acts_where_the_prompt_goes_on(gen, monkeypatch):
    calls = spy_latents(gen, monkeypatch)
    chain = [Segment("a person walks forward", 1.0, "generate", cycle=0.5),
             Segment("a person waves", 1.5, "generate", cycle=0.5)]
    opts = SynthesisOptions(fps=20, seed=3, switch_pose_weight=0.3, continue_pose_weight=0.6)
    result = generate(chain, opts, gen)
    owner = [p.segment for p in result.pieces]
    assert owner == [0, 0, 1, 1, 1]
    # The first piece (no pose before it) fully; the wave's first at the switch weight; the rest go on.
    assert [c["pose_weight"] for c in calls] == [1.0, 0.6, 0.3, 0.6, 0.6]
    assert all(c["pose"] is not None for c in calls[1:])
    monkeypatch.undo()
    # Weight 0 within a prompt: the periods after the first sample as if no pose was given.
    periods = [Segment("a person walks forward", 2.0, "generate", cycle=0.5)]
    free = generate(periods, SynthesisOptions(fps=20, seed=2, continue_pose_weight=0.0), gen)
    none = generate(periods, SynthesisOptions(fps=20, seed=2, join_pose="none"), gen)
    full = generate(periods, SynthesisOptions(fps=20, seed=2, continue_pose_weight=1.0), gen)
    np.testing.assert_allclose(free.features, none.features, atol=1e-5)
    assert not np.allclose(full.features[-10:], free.features[-10:])
    for bad in (-0.1, 1.5, float("nan"), True):
        with pytest.raises(SynthesisError, match="continue_pose_weight"):
            Synthesis(gen, periods, SynthesisOptions(continue_pose_weight=bad))


def test_start_pose_from_a_bvh_file(gen, tiny_dataset, tmp_path):
    from core.motion import Motion
    from core.skeleton import Skeleton

    clip = tiny_dataset.clips("train")[1]
    path = tmp_path / "start.bvh"
    tiny_dataset.motion(clip).write_bvh(path, unit="cm")
    r = generate([("a person walks forward", 1.0)], SynthesisOptions(fps=20, seed=0, start_pose=str(path)), gen)
    free = generate([("a person walks forward", 1.0)], SynthesisOptions(fps=20, seed=0), gen)
    assert not np.allclose(r.features, free.features)
    stick = Skeleton(("Hips", "Head"), (-1, 0), np.array([[0.0, 1.0, 0.0], [0.0, 0.5, 0.0]]))
    other = tmp_path / "stick.bvh"
    Motion(stick, np.tile(np.eye(3), (3, 2, 1, 1)), np.zeros((3, 3)), 30.0).write_bvh(other)
    with pytest.raises(SynthesisError, match="is not the model's"):
        generate([("a person walks forward", 1.0)], SynthesisOptions(start_pose=str(other)), gen)


def test_start_pose_from_a_bvh_of_another_skeleton(gen, tmp_path):
    """A CMU-shaped BVH (tests/synth.py: 31 joints, its own unit, 120 fps) starts from its last frame
    on the model's rig, as the retargeter puts it there; its bone-twist corrections are not applied."""
    import synth
    from core.bvh import read_bvh
    from core.retarget import bvh_to_canonical

    path = tmp_path / "cmu.bvh"
    synth.write(synth.cmu_like_bvh(frames=12), path)
    on_rig, bone_map = bvh_to_canonical(read_bvh(path), gen.autoencoder.skeleton)
    assert bone_map.family == "mocap" and on_rig.skeleton is gen.autoencoder.skeleton
    np.testing.assert_array_equal(start_features(gen, str(path)), start_features(gen, on_rig))


def start_features(gen, pose):
    """The ``(D,)`` features a request conditions its first piece on, for ``start_pose=pose``."""
    return Synthesis(gen, [("a person walks forward", 1.0)], SynthesisOptions(start_pose=pose)).start_pose.numpy()


@pytest.mark.parametrize("fps", [20.0, 24.0, 30.0, 60.0, 120.0])
def test_a_start_pose_is_the_clips_real_last_frame_at_any_rate(gen, tiny_dataset, fps):
    from core.features import decode, encode

    lay = layout_for(tiny_dataset.skeleton)
    clip = tiny_dataset.clips("train")[2]
    at_20 = decode(clip.features, tiny_dataset.skeleton, tiny_dataset.fps)
    motion = at_20.resampled(fps)
    got = start_features(gen, motion)
    last = encode(motion)[-1]
    moving = np.ones(lay.dim, bool)
    for block in ("yaw_velocity", "root_velocity", "velocities"):
        moving[lay.slices[block]] = False
    # The pose is the clip's own last frame, not one resampled away ...
    np.testing.assert_allclose(got[moving], last[moving], atol=1e-6)
    # ... and its velocities are the last frame's, in steps per model frame (20 fps): the same
    # motion at 20 fps ends in nearly the same steps (the clips end within one source frame).
    sl = lay.slices["velocities"]
    np.testing.assert_allclose(got[sl], last[sl] * fps / 20.0, atol=1e-6)
    ref = encode(at_20)[-1][sl]
    assert np.abs(ref).max() > 1e-3  # the clip is moving at its end
    assert np.abs(got[sl] - ref).max() < 0.35 * np.abs(ref).max() + 2e-3
    # A change to the last frame is a change to the start pose (it used to be dropped at 30 fps).
    bent = Motion(motion.skeleton, motion.rotations.copy(), motion.root_positions.copy(), motion.fps)
    bent.root_positions[-1, 0] += 0.05
    assert not np.allclose(start_features(gen, bent), got)


def test_a_start_pose_with_values_that_are_not_finite_is_refused(gen, tiny_dataset, tmp_path):
    from core.features import decode

    motion = decode(tiny_dataset.clips("train")[2].features, tiny_dataset.skeleton, tiny_dataset.fps).resampled(30)
    for bad in (np.nan, np.inf):
        broken = Motion(motion.skeleton, motion.rotations.copy(), motion.root_positions.copy(), motion.fps)
        broken.root_positions[-1, 1] = bad
        with pytest.raises(SynthesisError, match="not finite"):
            start_features(gen, broken)
    # A BVH whose last frame holds 1e300 (finite in the file, not as a pose): refused, not played.
    path = tmp_path / "huge.bvh"
    motion.write_bvh(path, unit="cm")
    lines = path.read_text().rstrip("\n").split("\n")
    lines[-1] = " ".join(["1e300"] * len(lines[-1].split()))
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(SynthesisError, match="not finite"):
        start_features(gen, str(path))


def test_chaining_a_30_fps_result_starts_from_its_moving_last_frame(gen, tmp_path):
    first = generate([("a person walks forward", 2.0)], SynthesisOptions(fps=30, seed=1), gen)
    path = tmp_path / "first.bvh"
    first.motion.write_bvh(path, unit="cm")
    lay = layout_for(gen.autoencoder.skeleton)
    got = start_features(gen, str(path))
    from core.features import encode

    want = encode(first.motion)[-1][lay.slices["velocities"]] * 30 / 20.0  # the result's own last steps
    assert np.abs(got[lay.slices["velocities"]]).max() > 0.3 * np.abs(want).max() > 0  # not a frozen pose
    np.testing.assert_allclose(got[lay.slices["velocities"]], want, atol=0.02 * np.abs(want).max() + 1e-4)


@pytest.mark.parametrize("seed", [-1, 10**30, 2**31, 2**63, True, 1.5])
def test_seeds_have_one_range(gen, seed):
    from core.synthesis import MAX_SEED

    with pytest.raises(SynthesisError, match=f"seed must be a whole number from 0 to {MAX_SEED}"):
        SynthesisOptions(seed=seed)
    with pytest.raises(Exception, match="seed must be a whole number from 0 to 2\\*\\*63 - 1"):
        gen.latents(["a person walks forward"], [2**63 if isinstance(seed, bool) or seed >= 0 else seed])


def test_the_top_seeds_are_distinct_motions(gen):
    from core.synthesis import MAX_SEED

    a = generate([("a person walks forward", 1.0)], SynthesisOptions(fps=20, seed=MAX_SEED), gen)
    b = generate([("a person walks forward", 1.0)], SynthesisOptions(fps=20, seed=0), gen)
    assert not np.allclose(a.features, b.features)  # no wrap-around onto seed 0


def test_numpy_numbers_are_numbers(gen):
    r = generate([("a person walks forward", np.float32(1.5), "repeat", False, np.float64(0.7))],
                 SynthesisOptions(fps=np.float32(30.0), seed=np.int64(4)), gen)
    assert r.motion.num_frames == 45
    for bad in (np.float32(0.0), np.float32("nan")):
        with pytest.raises(SynthesisError, match="must last more than 0 seconds"):
            generate([("a person walks forward", bad)], SynthesisOptions(), gen)


@pytest.mark.parametrize("text, want", [
    ("walk forward:6", ("walk forward", 6.0)), ("walk forward:6s", ("walk forward", 6.0)),
    ("walk: 6 sec", ("walk", 6.0)), ("walk:1.5min", ("walk", 90.0)), ("walk:.5", ("walk", 0.5)),
    ("a person says: hello there", ("a person says: hello there", 10.0)),
])
def test_segment_lengths_take_units(text, want):
    from core.cli import parse_segment

    assert parse_segment(text, 10.0) == want


@pytest.mark.parametrize("text", ["walk forward:6h", "walk:6 frames", "walk:6.5.3", "walk:2x"])
def test_a_length_we_cannot_read_is_refused_not_taken_as_prompt(text):
    from core.cli import parse_segment

    with pytest.raises(SynthesisError, match="unit we do not read|is not a length"):
        parse_segment(text, 10.0)


@pytest.mark.parametrize("flags, message", [
    (["--seed", "-1"], "seed must be a whole number from 0 to 2147483647, got -1"),
    (["--seed", str(10**30)], "seed must be a whole number from 0 to 2147483647"),
    (["--guidance", "nan"], "guidance scale must be a number of 0 or more, got nan"),
    (["--guidance", "-2"], "guidance scale must be a number of 0 or more"),
    (["--segment", "walk forward:6s", "--segment", "wave:4 hours"], "unit we do not read"),
])
def test_cli_refuses_bad_options_before_the_models_load(flags, message, tmp_path, monkeypatch, capsys):
    from core.cli import main as cli_main
    from core.generator import PhaseGenerator

    def no_models(*args, **kwargs):
        raise AssertionError("the models were loaded for a request that was bad from the start")

    monkeypatch.setattr(PhaseGenerator, "shipped", classmethod(no_models))
    prompt = [] if "--segment" in flags else ["a person walks forward"]
    assert cli_main(["generate", *prompt, *flags, "--out", str(tmp_path / "x.bvh")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1
    assert not (tmp_path / "x.bvh").exists()


def test_the_result_is_cleaned_up_unless_switched_off(gen):
    from core.features import decode

    req = [("a person walks forward", 2.0), ("a person waves", 1.5)]
    on = generate(req, SynthesisOptions(fps=30, seed=2), gen)
    off = generate(req, SynthesisOptions(fps=30, seed=2, cleanup=False), gen)
    np.testing.assert_array_equal(on.features, off.features)  # the decoder's features either way
    raw = decode(off.features, off.motion.skeleton, 30)
    # Off: the decoder's motion, as it is.
    np.testing.assert_array_equal(off.motion.rotations, raw.rotations)
    np.testing.assert_array_equal(off.motion.root_positions, raw.root_positions)
    assert off.raw_motion is off.motion
    # On: cleaned, with the raw motion kept beside it.
    np.testing.assert_array_equal(on.raw_motion.rotations, raw.rotations)
    assert not np.allclose(on.motion.rotations, raw.rotations)
    assert np.isfinite(on.motion.positions()).all() and on.motion.num_frames == raw.num_frames
    with pytest.raises(SynthesisError, match="cleanup must be True or False"):
        SynthesisOptions(cleanup="no")


def test_a_cleaned_loop_is_still_a_loop(gen, monkeypatch):
    import core.cleanup
    from core.features import encode

    calls = []
    real = core.cleanup._clean_up

    def spy(motion, contacts, config, loop, next_root, rule):
        calls.append({"loop": loop, "next_root": next_root, "contacts": contacts, "rule": rule})
        return real(motion, contacts, config, loop, next_root, rule)

    monkeypatch.setattr(core.cleanup, "_clean_up", spy)
    one = generate([Segment("a person waves", 3.0, loop=True, cycle=1.0)], SynthesisOptions(fps=30, seed=2), gen)
    two = generate([Segment("a person waves", 6.0, loop=True, cycle=1.0)], SynthesisOptions(fps=30, seed=2), gen)
    T = one.motion.num_frames
    # It is cleaned as a loop, on the decoder's contact labels, and the root it is told follows the
    # last frame is the one the decoder makes there (the first frame of the second period).
    assert calls[0]["loop"] and calls[1]["loop"]
    assert calls[0]["rule"] is gen.autoencoder.contact_rule  # the rig's calibration, where it has one
    np.testing.assert_array_equal(calls[0]["contacts"], one.features[:, -4:])
    position, rotation = calls[0]["next_root"]
    np.testing.assert_allclose(position, two.raw_motion.root_positions[T], atol=1e-5)
    np.testing.assert_allclose(rotation, two.raw_motion.rotations[T, 0], atol=1e-5)
    # The frame after the last is the first (all but the last frame's step, which only the longer has).
    a, b = encode(one.motion), encode(two.motion)
    np.testing.assert_allclose(b[T: 2 * T - 1], a[: T - 1], atol=1e-5)
    np.testing.assert_allclose(b[: T - 1], a[: T - 1], atol=1e-5)
    # The cleaned loop says where its next cycle starts: where the twice-as-long loop's second does.
    position, rotation = one.loop_next_root
    np.testing.assert_allclose(position[[0, 2]], two.motion.root_positions[T, [0, 2]], atol=2e-3)
    np.testing.assert_allclose(rotation, two.motion.rotations[T, 0], atol=2e-3)
    generate([("a person walks forward", 1.0), ("a person waves", 1.0)], SynthesisOptions(fps=30), gen)
    assert not calls[-1]["loop"]  # a chain is no loop


def test_no_cleanup_flag(gen, tmp_path, monkeypatch):
    import argparse

    from core.cli import add_request_arguments, build_parser, main as cli_main, request_from_args
    from core.generator import PhaseGenerator

    parse = lambda *flags: request_from_args(build_parser().parse_args(  # noqa: E731
        ["generate", "a person walks forward", *flags, "--out", "x.bvh"]))[1]
    assert parse().cleanup is True and parse("--no-cleanup").cleanup is False
    batch = argparse.ArgumentParser()  # the batch's arguments are the same code
    add_request_arguments(batch, prompt_flag=True)
    assert request_from_args(batch.parse_args(["--prompt", "walk", "--no-cleanup"]))[1].cleanup is False
    # The command writes the decoder's motion with the flag, and the cleaned one without it.
    monkeypatch.setattr(PhaseGenerator, "shipped", classmethod(lambda cls, *a, **k: gen))
    args = ["generate", "--segment", "a person walks forward:2", "--segment", "a person waves:1.5", "--seed", "2"]
    assert cli_main(args + ["--out", str(tmp_path / "on.npz")]) == 0
    assert cli_main(args + ["--no-cleanup", "--out", str(tmp_path / "off.npz")]) == 0
    on, off = Motion.load_npz(tmp_path / "on.npz"), Motion.load_npz(tmp_path / "off.npz")
    req = [("a person walks forward", 2.0), ("a person waves", 1.5)]
    raw = generate(req, SynthesisOptions(fps=30, seed=2, cleanup=False), gen).motion
    np.testing.assert_allclose(off.rotations, raw.rotations, atol=1e-5)  # the file holds float32 quaternions
    assert np.abs(on.rotations - raw.rotations).max() > 1e-3


def test_continue_pose_weight_flag():
    import argparse

    from core.cli import add_request_arguments, build_parser, request_from_args

    parse = lambda *flags: request_from_args(build_parser().parse_args(  # noqa: E731
        ["generate", "a person walks forward", "--mode", "generate", *flags, "--out", "x.bvh"]))[1]
    assert parse().continue_pose_weight == CONTINUE_POSE_WEIGHT
    assert parse("--continue-pose-weight", "0.4").continue_pose_weight == pytest.approx(0.4)
    batch = argparse.ArgumentParser()  # the batch's arguments are the same code
    add_request_arguments(batch, prompt_flag=True)
    opts = request_from_args(batch.parse_args(["--prompt", "walk", "--continue-pose-weight", "0"]))[1]
    assert opts.continue_pose_weight == 0.0
    with pytest.raises(SynthesisError, match="continue_pose_weight must lie between 0 and 1"):
        parse("--continue-pose-weight", "2")


def test_a_segment_s_own_seed_picks_its_samples_and_bad_ones_are_refused(gen):
    opts = SynthesisOptions(fps=20, seed=3)
    chain = generate([("a person walks forward", 2.0), ("a person waves", 2.0)], opts, gen)
    own = generate([("a person walks forward", 2.0), Segment("a person waves", 2.0, seed=4)], opts, gen)
    np.testing.assert_array_equal(chain.features, own.features)  # seed 4 is what the second sample had
    other = generate([("a person walks forward", 2.0), Segment("a person waves", 2.0, seed=40)], opts, gen)
    assert not np.allclose(chain.features[-20:], other.features[-20:])
    for bad in (-1, 2.5, True, 2 ** 31):
        with pytest.raises(SynthesisError, match="the seed must be a whole number"):
            generate([Segment("a person walks forward", 2.0, seed=bad)], opts, gen)
