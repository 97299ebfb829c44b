"""The stage-by-stage probe (benchmarks/probe_stages.py): how its accuracies are counted, and that the
oracle stage plays each clip's own primary segment at that segment's own period."""

import numpy as np
import pytest
import torch

from core.phase import latent_from_phases

from benchmark_modules import load_benchmark

probe_stages = load_benchmark("probe_stages")


def test_scores_count_each_label_and_skip_unstyled_clips():
    labels = [("walk", "elderly"), ("walk", ""), ("raise", "normal"), ("raise", "normal")]
    s = probe_stages.stage_scores(["walk", "walk", "wave", "raise"], ["elderly", "sad", "normal", "tired"], labels)
    assert s["content"] == {"right": 3, "scored": 4, "accuracy": 0.75}
    assert s["style"] == {"right": 2, "scored": 3, "accuracy": round(2 / 3, 4)}  # the unstyled clip is not scored
    assert s["per_content"] == {"raise": 0.5, "walk": 1.0}
    assert s["per_style"] == {"elderly": 1.0, "normal": 0.5}
    assert s["confused_content"] == [["raise", "wave", 1]]
    assert s["confused_style"] == [["normal", "tired", 1]]
    with pytest.raises(ValueError):
        probe_stages.stage_scores(["walk"], ["sad", "sad"], labels[:1])


def test_oracle_plays_each_clips_own_primary_segment(tiny_dataset, tiny_generator):
    clips = [c for c in tiny_dataset.clips("train") if c.segments][:3]
    feats, index = probe_stages.oracle_features(tiny_generator, clips, seconds=1.5)
    assert index == [0, 1, 2] and len(feats) == 3
    ae = tiny_generator.autoencoder
    for f, c in zip(feats, clips):
        assert f.shape == (30, ae.feature_dim)
        a, b = c.segments[0]
        x = torch.from_numpy(np.array(c.features[a:b + 1], np.float32))[None]
        with torch.no_grad():
            z = latent_from_phases(ae.encode(x, torch.tensor([0]), torch.tensor([b - a])))
        own = tiny_generator.decode(z, np.array([(b - a) / tiny_generator.fps]), 30)[0].numpy()
        np.testing.assert_allclose(f, own, atol=1e-5)
    assert not np.allclose(feats[0], feats[1])  # each clip its own latent, not the first one's


def test_oracle_plays_a_clip_of_an_action_done_once_whole_and_once(tiny_dataset, tiny_generator, monkeypatch):
    clips = [c for c in tiny_dataset.clips("train") if c.segments][:2]
    monkeypatch.setattr(tiny_generator.denoiser, "meta", {"training": {"one_off_contents": [clips[0].content]}},
                        raising=False)
    assert probe_stages.one_off_of(tiny_generator) == (clips[0].content,)
    frames = len(clips[0].features) + 20
    feats, _ = probe_stages.oracle_features(tiny_generator, clips, seconds=frames / tiny_generator.fps)
    ae, c = tiny_generator.autoencoder, clips[0]
    x = torch.from_numpy(np.array(c.features, np.float32))[None]
    with torch.no_grad():
        z = latent_from_phases(ae.encode(x, torch.tensor([0]), torch.tensor([len(c.features) - 1])))
    own = tiny_generator.decode(z, np.array([(len(c.features) - 1) / tiny_generator.fps]), frames,
                                once=np.array([True]))[0].numpy()
    np.testing.assert_allclose(feats[0], own, atol=1e-5)  # the whole clip as one period, played once
    np.testing.assert_allclose(feats[0][-5:], np.repeat(feats[0][-1:], 5, 0), atol=1e-5)  # then held
    if clips[1].content != c.content:
        assert np.abs(np.diff(feats[1][-5:], axis=0)).max() > 1e-6  # the other content still repeats


def test_one_off_variants_play_each_clip_every_way_at_the_asked_length(tiny_dataset, tiny_generator):
    clips = [c for c in tiny_dataset.clips("train") if c.segments][:2]
    frames = max(len(c.features) for c in clips) + 10  # longer than every clip: the once-played one is held
    D = tiny_generator.autoencoder.feature_dim
    generated = [np.full((frames, D), 7.0, np.float32) for _ in clips]
    out = probe_stages.one_off_variants(tiny_generator, clips, seconds=frames / tiny_generator.fps,
                                        generated=generated)
    assert set(out) == {"periodic_primary", "periodic_longest", "periodic_whole_clip", "whole_clip_once_then_held",
                        "generated_after_a_lead_in_from_rest"}
    for feats in out.values():
        assert len(feats) == 2 and all(f.shape == (frames, D) for f in feats)
    primary, _ = probe_stages.oracle_features(tiny_generator, clips, seconds=frames / tiny_generator.fps)
    np.testing.assert_allclose(out["periodic_primary"][0], primary[0], atol=1e-5)
    for once, c in zip(out["whole_clip_once_then_held"], clips):
        n = len(c.features)
        assert np.allclose(once[n:], once[n - 1]) and not np.allclose(once[:n], once[n - 1])
    led = out["generated_after_a_lead_in_from_rest"][0]
    np.testing.assert_allclose(led[:6], np.repeat(np.asarray(clips[0].features[0])[None], 6, 0), atol=1e-6)
    np.testing.assert_allclose(led[18:], 7.0)  # the generated motion follows the 0.3 s hold and 0.6 s fade


def test_segment_and_reconstructed_stages_split_the_segment_choice_from_the_autoencoder(tiny_dataset, tiny_generator):
    clips = [c for c in tiny_dataset.clips("train") if c.segments][:2]
    frames = 2 * max(len(c.features) for c in clips)
    seconds = frames / tiny_generator.fps
    seg = probe_stages.segment_features(tiny_generator, clips, seconds)
    rec = probe_stages.reconstructed_features(tiny_generator, clips, seconds)
    ae = tiny_generator.autoencoder
    for s, r, c in zip(seg, rec, clips):
        a, b = c.segments[0]
        n = b - a + 1
        assert s.shape == (frames, ae.feature_dim)
        np.testing.assert_array_equal(s[:n], np.asarray(c.features[a:b + 1]))  # the real frames, no model
        np.testing.assert_array_equal(s[n:2 * n], s[:n])  # then again
        x = torch.from_numpy(np.array(c.features, np.float32))[None]
        with torch.no_grad():
            own = ae(x, torch.tensor([a]), torch.tensor([b]), torch.tensor([len(c.features)]))[0].numpy()
        assert r.shape == own.shape  # the clip's own length: shorter than asked
        np.testing.assert_allclose(r, own, atol=1e-6)
