"""Heading that holds: the travel head (the turn a prompt means) and the synthesizer's correction of
each period's decoded turn to it, in repeat mode, generate mode and across segments."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from core.denoiser import CONFIGS, PhaseDenoiser, TravelHead
from core.errors import CheckpointError, SynthesisError
from core.generator import PhaseGenerator
from core.synthesis import SIDELESS_TURN, STRAIGHT_TURN, Segment, Synthesis, SynthesisOptions


def _heading_change(result) -> float:
    """Degrees the root turned from the first frame to the last, unwrapped."""
    yaw = np.unwrap(result.motion.heading())
    return float(np.degrees(yaw[-1] - yaw[0]))


def _with_rates(gen, monkeypatch, table: dict[str, tuple[float, float]]):
    """Make the travel head read ``prompt -> (signed, size)`` degrees per second."""
    def predicted(prompts):
        out = np.zeros((len(prompts), 4))
        for i, p in enumerate(prompts):
            signed, size = table[p]
            out[i, 0], out[i, 3] = math.radians(signed), math.radians(size)
        return out

    monkeypatch.setattr(gen, "predicted_travel", predicted)


def _run(gen, segments, **options):
    s = Synthesis(gen, segments, SynthesisOptions(fps=20.0, cleanup=False, **options))
    list(s.run())
    return s.result


def test_the_head_is_odd_in_side_and_even_in_size_and_speed():
    torch.manual_seed(0)
    head = TravelHead(16)
    head.mean.copy_(torch.tensor([0.0, 0.0, 1.2, 0.3]))
    head.std.copy_(torch.tensor([0.5, 0.1, 0.4, 0.2]))
    t, m = torch.randn(5, 16), torch.randn(5, 16)
    a, b = head.rates(t, m), head.rates(m, t)
    torch.testing.assert_close(a[:, :2], -b[:, :2])  # the mirror image turns the other way
    torch.testing.assert_close(a[:, 2:], b[:, 2:])  # as fast, as far
    same = head.rates(t, t)  # a prompt that names no side: no signed turn, no sideways travel
    assert torch.all(same[:, :2] == 0) and torch.all(same[:, 2:] != 0)


@pytest.mark.parametrize("signed", [0.0, 1.5])  # a slight signed rate is the head's noise
def test_a_straight_prompt_keeps_its_heading_where_free_periods_drift(tiny_generator, monkeypatch, signed):
    gen = tiny_generator
    _with_rates(gen, monkeypatch, {"a person walks forward": (signed, 2.0)})
    seg = [Segment("a person walks forward", 600.0, cycle=1.3)]  # ten minutes
    free = _run(gen, seg, heading="free")
    held = _run(gen, seg)
    assert abs(_heading_change(free)) > 20.0  # the random model's period turns; repetition adds it up
    assert abs(_heading_change(held)) < 1.0, _heading_change(held)
    # only the yaw rate changed: the pose and the root's speed in its heading frame are the decoder's
    from core.features import layout_for

    sl = layout_for(gen.autoencoder.skeleton).slices
    np.testing.assert_allclose(held.features[:, sl["rotations"]], free.features[:, sl["rotations"]], atol=1e-6)
    np.testing.assert_allclose(held.features[:, sl["root_velocity"]], free.features[:, sl["root_velocity"]],
                               atol=1e-6)


@pytest.mark.parametrize("mode", ["repeat", "generate"])
def test_a_turning_prompt_turns_at_the_rate_it_means(tiny_generator, monkeypatch, mode):
    assert math.radians(20.0) > STRAIGHT_TURN
    gen = tiny_generator
    _with_rates(gen, monkeypatch, {"a person turns left while walking": (20.0, 20.0)})
    result = _run(gen, [Segment("a person turns left while walking", 30.0, mode=mode, cycle=1.5)])
    assert _heading_change(result) == pytest.approx(20.0 * 30.0, rel=0.02)


def test_each_segment_turns_as_its_own_prompt_means(tiny_generator, monkeypatch):
    gen = tiny_generator
    _with_rates(gen, monkeypatch, {"a person walks forward": (0.0, 1.0), "a person turns right": (-30.0, 30.0)})
    result = _run(gen, [Segment("a person walks forward", 20.0, cycle=1.2), Segment("a person turns right", 10.0,
                                                                                   cycle=1.5)])
    yaw = np.degrees(np.unwrap(result.motion.heading()))
    n = 20 * 20  # the first segment's frames at 20 fps
    assert abs(yaw[n - 20] - yaw[0]) < 2.0  # straight, until the cross-fade half a second before the join
    assert yaw[-1] - yaw[n + 20] == pytest.approx(-30.0 * (10.0 - 1.0 - 0.05), rel=0.03)


@pytest.mark.parametrize("size", [20.0, 45.0])  # the turning walks' rate ("walks in a circle"); "turns around"
def test_a_turn_of_no_given_side_keeps_the_sample_s_side(tiny_generator, monkeypatch, size):
    gen = tiny_generator
    assert size > math.degrees(SIDELESS_TURN)
    _with_rates(gen, monkeypatch, {"a person turns around": (0.0, size)})
    seg = [Segment("a person turns around", 20.0, cycle=1.4)]
    free = _heading_change(_run(gen, seg, heading="free"))
    held = _heading_change(_run(gen, seg))
    assert np.sign(held) == np.sign(free) and abs(held) == pytest.approx(size * 20.0, rel=0.03)


def test_a_gentle_turn_to_a_named_side_turns_that_way_at_its_own_rate(tiny_generator, monkeypatch):
    gen = tiny_generator  # "walks in a wide circle to the left": the side named, a smaller signed rate
    _with_rates(gen, monkeypatch, {"a person walks in a wide circle to the left": (11.0, 16.0)})
    seg = [Segment("a person walks in a wide circle to the left", 20.0, cycle=1.3)]
    assert _heading_change(_run(gen, seg)) == pytest.approx(11.0 * 20.0, rel=0.03)


def test_a_model_without_the_head_plays_periods_as_decoded(tiny_generator):
    gen = tiny_generator
    old = PhaseGenerator(PhaseDenoiser(dataclasses.replace(gen.denoiser.config, travel_head=False)).eval(),
                         gen.autoencoder, fps=gen.fps)
    old.text = gen.text
    assert old.predicted_travel(["a person walks"]) is None
    seg = [Segment("a person walks", 10.0, cycle=1.2)]
    np.testing.assert_array_equal(_run(old, seg).features, _run(old, seg, heading="free").features)
    with pytest.raises(SynthesisError, match="heading must be one of"):
        SynthesisOptions(heading="north")


def test_the_head_is_saved_with_the_model_and_older_checkpoints_load_without_it(tmp_path):
    cfg = CONFIGS["tiny"]
    model = PhaseDenoiser(cfg)
    model.travel_head.mean.copy_(torch.tensor([0.0, 0.0, 1.1, 0.2]))
    model.save(str(tmp_path / "with"))
    back = PhaseDenoiser.load(str(tmp_path / "with"))
    torch.testing.assert_close(back.travel_head.mean, model.travel_head.mean)
    text = torch.randn(3, cfg.text_dim)
    torch.testing.assert_close(back.predict_travel(text, text.flip(0)), model.predict_travel(text, text.flip(0)))
    PhaseDenoiser(dataclasses.replace(cfg, travel_head=False)).save(str(tmp_path / "without"))
    assert PhaseDenoiser.load(str(tmp_path / "without")).travel_head is None
    # a config that says it has the head, over weights that do not hold one: refused by name
    import json

    meta = json.loads((tmp_path / "without" / "config.json").read_text())
    meta["config"]["travel_head"] = True
    (tmp_path / "without" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="travel_head"):
        PhaseDenoiser.load(str(tmp_path / "without"))
