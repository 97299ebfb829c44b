"""Balanced training draws: rare contents (a union's 2 cartwheels beside 2,700 walks) drawn more often."""

from __future__ import annotations

import types

import numpy as np
import pytest
import torch

from core.errors import ConfigError
from core.train.common import sampling_weights
from core.train.diffusion import row_weights
from core.train.evaluator import fit_probe


def clips(*contents, style=""):
    return [types.SimpleNamespace(content=c, style=style) for c in contents]


def test_balance_zero_is_the_uniform_draw_it_always_was():
    assert sampling_weights(clips("walk", "walk", "jump"), 0.0) is None


def test_balance_one_draws_every_content_alike():
    cs = clips(*(["walk"] * 98 + ["cartwheel"] * 2 + ["hop"] * 2))
    p = sampling_weights(cs, 1.0)
    share = {k: p[[i for i, c in enumerate(cs) if c.content == k]].sum() for k in ("walk", "cartwheel", "hop")}
    np.testing.assert_allclose(list(share.values()), [1 / 3] * 3)
    half = sampling_weights(cs, 0.5)  # a square-root middle: rare more often, common still most
    assert half[-2] > 1 / len(cs) and half[:98].sum() > half[98:100].sum()
    with pytest.raises(ConfigError):
        sampling_weights(cs, -1.0)


def test_a_take_of_several_actions_is_drawn_as_its_rarest():
    cs = clips(*(["run"] * 50 + ["walk"] * 40 + ["run+jump+walk", "jump"]))
    p = sampling_weights(cs, 1.0)
    # the sequence take is a jump (2 clips hold one), not a run (51) nor a walk (41)
    np.testing.assert_allclose([p[:50].sum(), p[50:90].sum(), p[90:].sum()], [1 / 3] * 3)
    np.testing.assert_allclose(p[90], p[91])


def test_balance_by_style_draws_a_rare_style_of_a_content_as_often_as_a_common_one():
    # 90 normal walks and 2 elderly ones (Dataset-2 beside Dataset-1), and 8 runs
    cs = clips(*["walk"] * 90, style="normal") + clips("walk", "walk", style="elderly") + clips(*["run"] * 8)
    by_content = sampling_weights(cs, 1.0)
    np.testing.assert_allclose(by_content[90:92].sum(), 0.5 * 2 / 92)  # the walks' half, shared by clips
    by_style = sampling_weights(cs, 1.0, by_style=True)
    np.testing.assert_allclose([by_style[:90].sum(), by_style[90:92].sum(), by_style[92:].sum()], [1 / 3] * 3)
    assert sampling_weights(cs, 0.0, by_style=True) is None
    table = types.SimpleNamespace(clips=cs, clip=np.arange(len(cs)))
    np.testing.assert_allclose(row_weights(table, 1.0, by_style=True), by_style)


def test_row_weights_split_a_clips_share_over_its_segments():
    table = types.SimpleNamespace(clips=clips("walk", "walk", "jump"), clip=np.array([0, 0, 0, 1, 2]))
    w = row_weights(table, 1.0)
    np.testing.assert_allclose([w[:3].sum() + w[3], w[4]], [0.5, 0.5])
    np.testing.assert_allclose(w[:3], w[0])


def test_a_balanced_probe_predicts_a_rare_class():
    torch.manual_seed(0)
    x = torch.cat([torch.randn(500, 4) + torch.tensor([1.0, 0, 0, 0]), torch.randn(5, 4) + torch.tensor([1.5, 0, 0, 0])])
    y = torch.tensor([0] * 500 + [1] * 5)
    plain, balanced = torch.nn.Linear(4, 2), torch.nn.Linear(4, 2)
    fit_probe(plain, x, y, 50)
    fit_probe(balanced, x, y, 50, balance=1.0)
    rare = x[-5:]
    assert (balanced(rare).argmax(-1) == 1).sum() > (plain(rare).argmax(-1) == 1).sum()
