"""The generate-mode pose-weight benchmark's helpers (benchmarks/continue_pose.py): a jerk at a join is
seen as one and a smooth join is not, and the captions it plays cover every (content, style) pair
before any repeats."""

import numpy as np

from core.data.captions import canonical_style

from benchmark_modules import load_benchmark

continue_pose = load_benchmark("continue_pose")


def test_a_jerk_at_a_join_stands_out_and_a_smooth_join_does_not(tiny_dataset):
    clip = tiny_dataset.clips("train")[0]
    pos = tiny_dataset.layout.slices["positions"]
    T = 60
    f = np.repeat(np.asarray(clip.features[:1], np.float32), T, axis=0)
    # Every joint moves 1 cm a frame along x (an ordinary step of 10 mm) ...
    steady = f.copy()
    xyz = steady[:, pos].reshape(T, -1, 3)
    xyz[:] = xyz[:1]
    xyz[..., 0] += 0.01 * np.arange(T, dtype=np.float32)[:, None]
    steady[:, pos] = xyz.reshape(T, -1)
    smooth = continue_pose.join_ratios(steady, [20], tiny_dataset, 5)
    assert len(smooth) == 1 and np.isclose(smooth[0][0], 0.01, atol=1e-5) and np.isclose(smooth[0][1], 0.01, atol=1e-5)
    # ... and a pose jump of 8 cm at frame 21: the join at 20 sees it, a join far from it does not.
    jerk = steady.copy()
    xyz = jerk[:, pos].reshape(T, -1, 3)
    xyz[21:, :, 1] += 0.08
    jerk[:, pos] = xyz.reshape(T, -1)
    (near,), (far,) = (continue_pose.join_ratios(jerk, [j], tiny_dataset, 5) for j in (20, T - 10))
    assert near[0] / near[1] > 5 and far[0] / far[1] < 1.01
    # Joins closer to an end than the window are left out.
    assert continue_pose.join_ratios(jerk, [2, T - 2], tiny_dataset, 5) == []
    assert continue_pose.acceleration(steady, tiny_dataset) < 1e-6 < continue_pose.acceleration(jerk, tiny_dataset)


def test_the_captions_cover_every_content_and_style_pair_before_any_repeats(tiny_dataset):
    pairs = {(c.content, canonical_style(c.style)) for c in tiny_dataset.clips("test") if c.captions and c.style}
    assert len(pairs) >= 2
    picked = continue_pose.pick_clips(tiny_dataset, len(pairs), seed=0)
    assert {(c.content, canonical_style(c.style)) for c in picked} == pairs
    again = continue_pose.pick_clips(tiny_dataset, len(pairs), seed=0)
    assert [c.name for c in again] == [c.name for c in picked]  # the seed decides
    every = continue_pose.pick_clips(tiny_dataset, 10_000, seed=1)
    assert sorted(c.name for c in every) == sorted(c.name for c in tiny_dataset.clips("test")
                                                   if c.captions and c.content and c.style)
