"""The repertoire benchmark's reconstruction measure (benchmarks/new_actions.py): an autoencoder that
keeps a clip's movement scores its real root range and no error, one that freezes it scores none."""

import numpy as np
import pytest
import torch

from benchmark_modules import load_benchmark

new_actions = load_benchmark("new_actions")


class Identity(torch.nn.Module):
    def forward(self, x, t_s, t_e, lengths):
        return x.clone()


class Frozen(torch.nn.Module):
    """Every frame the segment's first: the pose kept, the movement lost."""

    def forward(self, x, t_s, t_e, lengths):
        return x[:, int(t_s[0]): int(t_s[0]) + 1].expand_as(x).clone()


def lifted(clip, metres: float):
    """``clip`` with its root raised by ``metres`` over the middle of its best segment (a jump)."""
    f = np.array(clip.features, np.float32)
    a, b = clip.segments[0]
    mid = slice(a + (b - a) // 3, a + 2 * (b - a) // 3 + 1)
    f[mid, 3] += metres
    return type(clip)(clip.name, clip.split, clip.content, clip.style, clip.captions, f, clip.segments)


def test_a_kept_movement_scores_its_real_range_and_a_frozen_one_none(tiny_dataset):
    clip = lifted(tiny_dataset.clips("train")[0], 0.4)
    kept = new_actions.reconstruction(Identity(), tiny_dataset, clip)
    assert kept["real_root_range_m"] == pytest.approx(kept["recon_root_range_m"]) and kept["real_root_range_m"] > 0.3
    assert kept["root_height_error_m"] == pytest.approx(0, abs=1e-6) and kept["joint_error_m"] == pytest.approx(0, abs=1e-6)
    frozen = new_actions.reconstruction(Frozen(), tiny_dataset, clip)
    assert frozen["recon_root_range_m"] == pytest.approx(0, abs=1e-6) and frozen["root_height_error_m"] > 0.05


def test_the_table_has_a_row_per_action_held_by_some_clip(tiny_dataset):
    content = tiny_dataset.clips("train")[0].content
    table = new_actions.reconstruction_table(Identity(), tiny_dataset, [content, "cartwheel"])
    assert list(table) == [content]  # no clip holds a cartwheel: no row, not a row of NaNs
    assert table[content]["clips"] == sum(c.content == content for c in tiny_dataset.clips())
    assert table[content]["joint_error_m"] == pytest.approx(0, abs=1e-6)


def test_the_trace_figure_draws_each_action_s_first_clips_and_nothing_for_none(tiny_dataset, tmp_path):
    content = tiny_dataset.clips("train")[0].content
    holding = [c for c in tiny_dataset.clips("train", mirror=False) + tiny_dataset.clips("val", mirror=False)
               + tiny_dataset.clips("test", mirror=False) if content in c.content.split("+")]
    path = tmp_path / "traces.png"
    drawn = new_actions.trace_figure(Frozen(), tiny_dataset, str(path), actions=(content, "cartwheel"), per_action=2)
    assert drawn == [c.name for c in holding[:2]] and path.stat().st_size > 1000
    real, rec = (p[:, 0, 1] for p in new_actions.decoded_pair(Frozen(), tiny_dataset, holding[0])[:2])
    assert len(real) == len(rec) == min(len(holding[0].features), new_actions.RECON_FRAMES)
    empty = tmp_path / "none.png"
    assert new_actions.trace_figure(Frozen(), tiny_dataset, str(empty), actions=("cartwheel",)) == []
    assert not empty.exists()
