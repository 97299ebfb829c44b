"""Actions done once: which contents are, how they are encoded and trained, and how they are played."""

import argparse
import dataclasses

import numpy as np
import pytest
import torch

from core.data.dataset import Clip
from core.errors import SynthesisError
from core.features import layout_for
from core.segments import ONE_OFF_SECONDS, one_off_clip, one_off_contents, played_once
from core.synthesis import Segment, SynthesisOptions, generate


def clip(content, frames, segment, name="c"):
    return Clip(name, "train", content, "normal", (f"a person does {content}",),
                np.zeros((frames, 4), np.float32), (segment,))


def test_a_clip_whose_best_period_is_a_small_part_of_it_is_done_once():
    assert one_off_clip(clip("raise", 50, (16, 32)), 20.0)  # 0.8 s of 2.5 s: a piece of the action
    assert not one_off_clip(clip("walk", 140, (10, 130)), 20.0)  # the period spans most of the clip
    long = int(ONE_OFF_SECONDS * 20) + 20
    assert not one_off_clip(clip("gestures", long, (5, 20)), 20.0)  # a long take of many things
    assert not one_off_clip(Clip("x", "train", "x", "", (), np.zeros((30, 4), np.float32), ()), 20.0)


def test_the_label_is_a_content_s_majority():
    clips = [clip("raise", 50, (16, 32)), clip("raise", 50, (16, 32)), clip("raise", 50, (2, 47)),
             clip("walk", 140, (10, 130)), clip("walk", 140, (60, 80))]
    assert one_off_contents(clips, 20.0) == ("raise",)
    out = played_once(clips, ("raise",))
    assert [c.segments for c in out[:3]] == [((0, 49),)] * 3  # every raise clip whole, as one period
    assert out[3] is clips[3] and out[4] is clips[4]  # the others untouched
    assert clips[0].segments == ((16, 32),)  # the input is not changed


@pytest.fixture(scope="module")
def gen(tiny_generator):
    return tiny_generator


def features(result):
    return result.features[:, layout_for(result.motion.skeleton).slices["rotations"]]


def test_once_plays_one_period_then_holds_the_pose_it_began_in(gen):
    opts = SynthesisOptions(fps=20, seed=1, cleanup=False)
    r = generate([Segment("a person raises a hand", 3.0, cycle=1.0, once=True)], opts, gen)
    rot = features(r)
    assert r.segments[0]["once"] is True and r.segments[0]["periods"] == 1.0 and r.segments[0]["pieces"] == 1
    # Held once the decoder's window (a few frames either side) is past the period's end at frame 20.
    np.testing.assert_allclose(rot[32:], np.repeat(rot[32:33], len(rot) - 32, 0), atol=1e-5)
    np.testing.assert_allclose(rot[-1], rot[0], atol=0.02)  # the end of a period is its start
    assert np.abs(np.diff(rot[:18], axis=0)).max() > 1e-4  # it moves while the action plays
    again = generate([Segment("a person raises a hand", 3.0, cycle=1.0, once=False)], opts, gen)
    torch.testing.assert_close(again.pieces[0].z, r.pieces[0].z)  # the same sample ...
    assert np.abs(np.diff(features(again)[32:], axis=0)).max() > 1e-4  # ... which repeated goes on moving


def test_a_period_longer_than_the_segment_is_played_faster_to_end_in_it(gen):
    r = generate([Segment("a person bows", 1.5, cycle=4.0, once=True)], SynthesisOptions(fps=20, seed=2), gen)
    assert r.segments[0]["cycle_s"] == pytest.approx(1.5)


def test_generate_mode_plays_a_once_segment_as_one_sample(gen):
    r = generate([Segment("a person bows", 4.0, mode="generate", cycle=1.0, once=True)],
                 SynthesisOptions(fps=20, seed=2), gen)
    assert r.segments[0]["pieces"] == 1


def test_none_asks_the_model_s_once_head(gen, monkeypatch):
    opts = SynthesisOptions(fps=20, seed=3, cleanup=False)
    assert gen.predicted_once(["a person bows"]) is None  # the tiny model has no head: nothing is done once
    assert generate([Segment("a person bows", 2.0, cycle=0.8)], opts, gen).segments[0]["once"] is False
    asked = []
    monkeypatch.setattr(gen, "predicted_once", lambda prompts: asked.append(list(prompts)) or
                        np.array([0.9 if "bows" in p else 0.1 for p in prompts]))
    r = generate([Segment("a person bows", 2.0, cycle=0.8), Segment("a person walks", 2.0, cycle=0.8),
                  Segment("a person bows", 2.0, cycle=0.8, once=False)], opts, gen)
    assert [s["once"] for s in r.segments] == [True, False, False]
    assert asked == [["a person bows", "a person walks"]]  # only the segments that leave it to the model


def test_a_once_head_reads_the_prompt():
    from core.denoiser import CONFIGS, PhaseDenoiser

    cfg = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16, once_head=True)
    model = PhaseDenoiser(cfg).eval()
    with torch.no_grad():
        model.once_head.net[-1].bias.fill_(5.0)
    p = model.predict_once(torch.zeros(2, 16))
    assert p.shape == (2,) and torch.all(p > 0.99)
    assert PhaseDenoiser(dataclasses.replace(cfg, once_head=False)).predict_once(torch.zeros(1, 16)) is None


def test_the_next_segment_starts_from_the_held_pose(gen, monkeypatch):
    calls = []
    real = gen.latents

    def latents(prompts, seeds, *a, **kw):
        calls.append(kw.get("pose"))
        return real(prompts, seeds, *a, **kw)

    monkeypatch.setattr(gen, "latents", latents)
    r = generate([Segment("a person bows", 2.0, cycle=1.0, once=True), Segment("a person walks", 2.0, cycle=0.8)],
                 SynthesisOptions(fps=20, seed=4, cleanup=False), gen)
    held = r.features[30]  # the bow ended at frame 20 and holds (the cross-fade begins at 35)
    np.testing.assert_allclose(calls[1][0].detach().numpy(), held, atol=2e-3)


def test_bad_once_values_are_refused(gen):
    for bad in ("yes", 1, 0.5):
        with pytest.raises(SynthesisError, match="once must be True, False or None"):
            generate([Segment("a person bows", 2.0, once=bad)], SynthesisOptions(fps=20), gen)


def test_once_flags():
    from core.cli import add_request_arguments, build_parser, request_from_args

    parse = lambda *flags: request_from_args(build_parser().parse_args(  # noqa: E731
        ["generate", "a person bows", *flags, "--out", "x.bvh"]))[0][0].once
    assert parse() is None and parse("--once") is True and parse("--no-once") is False
    batch = argparse.ArgumentParser()  # the batch's arguments are the same code
    add_request_arguments(batch, prompt_flag=True)
    assert request_from_args(batch.parse_args(["--prompt", "bow", "--once"]))[0][0].once is True


def test_training_with_one_off_encodes_those_clips_whole_and_teaches_the_head(tiny_dataset, monkeypatch, tmp_path):
    import core.train.diffusion as td
    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.autoencoder import PhaseAutoencoder
    from core.denoiser import CONFIGS, PhaseDenoiser

    torch.manual_seed(0)
    ae = PhaseAutoencoder(AE_CONFIGS["tiny"], tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std,
                          tiny_dataset.skeleton).eval()
    monkeypatch.setattr(td, "one_off_contents", lambda clips, fps: ("wave-left-hand", "wave-right-hand"))
    mcfg = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16, once_head=True)
    cfg = dataclasses.replace(td.TRAIN_CONFIGS["tiny"], steps=60, lr=3e-3, ema_decay=0.0, val_every=60,
                              one_off=True)
    training = td.DiffusionTraining(tiny_dataset, mcfg, cfg, autoencoder=ae)
    table = training.train_table
    waves = [k for k, i in enumerate(table.clip) if table.clips[i].content.startswith("wave-")]
    assert waves and all(table.once[k] == 1.0 for k in waves)
    assert all(table.t_s[k] == 0 and table.t_e[k] == len(table.clips[table.clip[k]].features) - 1 for k in waves)
    assert all(table.once[k] == 0.0 for k in range(len(table)) if k not in set(waves))
    start = training.validate()["val_once"]
    list(training.run())
    assert training.validate()["val_once"] < 0.5 * start
    assert training.summary()["one_off_contents"] == ["wave-left-hand", "wave-right-hand"]
    training.model.save(str(tmp_path / "d"))
    loaded = PhaseDenoiser.load(str(tmp_path / "d"))
    text = training.text.encode(["a person waves the left hand", "a person walks"])
    torch.testing.assert_close(loaded.predict_once(text), training.model.predict_once(text))


def test_the_diffusion_takes_the_contents_its_autoencoder_encoded_whole(tiny_dataset, monkeypatch):
    import core.train.diffusion as td
    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.autoencoder import PhaseAutoencoder
    from core.denoiser import CONFIGS

    ae = PhaseAutoencoder(AE_CONFIGS["tiny"], tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std,
                          tiny_dataset.skeleton).eval()
    monkeypatch.setattr(td, "one_off_contents", lambda clips, fps: ("wave-left-hand",))  # found in its own data
    mcfg = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16, once_head=True)
    cfg = dataclasses.replace(td.TRAIN_CONFIGS["tiny"], steps=1, one_off=True)
    assert td.DiffusionTraining(tiny_dataset, mcfg, cfg, autoencoder=ae).one_off == ("wave-left-hand",)
    ae.meta = {"training": {"one_off_contents": ["wave-right-hand"]}}  # what the autoencoder was trained on
    training = td.DiffusionTraining(tiny_dataset, mcfg, cfg, autoencoder=ae)
    assert training.one_off == ("wave-right-hand",)
    table = training.train_table
    assert all(table.once[k] == float(table.clips[i].content == "wave-right-hand") for k, i in enumerate(table.clip))


def test_the_evaluation_protocol_plays_a_once_prompt_as_the_synthesizer_does(gen, monkeypatch):
    monkeypatch.setattr(gen, "predicted_once", lambda prompts: np.array([0.9 if "bows" in p else 0.1 for p in prompts]))
    monkeypatch.setattr(gen, "predicted_cycle", lambda prompts: np.full(len(prompts), 1.5))
    bow, walk = gen.generate_batch(["a person bows", "a person walks"], [60, 60], [1, 1])
    # The bow plays its 1.5 s period once and holds; the walk plays on.
    np.testing.assert_allclose(bow[-20:], np.repeat(bow[-1:], 20, 0), atol=1e-5)
    assert np.abs(np.diff(walk[-20:], axis=0)).max() > 1e-5
    z, _ = gen.latents(["a person bows"], [1], cycle=[1.5])
    np.testing.assert_allclose(gen.decode(z, np.array([1.5]), 60, once=np.array([True]))[0].numpy(), bow, atol=1e-5)
    # A period longer than the clip is cut to it, so that the action ends within the clip.
    monkeypatch.setattr(gen, "predicted_cycle", lambda prompts: np.full(len(prompts), 5.0))
    short, = gen.generate_batch(["a person bows"], [40], [1])
    z, _ = gen.latents(["a person bows"], [1], cycle=[2.0])
    np.testing.assert_allclose(gen.decode(z, np.array([2.0]), 40, once=np.array([True]))[0].numpy(), short, atol=1e-5)
