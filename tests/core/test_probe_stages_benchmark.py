"""The stage-by-stage probe (benchmarks/probe_stages.py): how its accuracies are counted, and that the
oracle stage plays each clip's own primary segment at that segment's own period."""

import importlib.util
import os

import numpy as np
import pytest
import torch

from core.phase import latent_from_phases

PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "benchmarks",
                    "probe_stages.py")
spec = importlib.util.spec_from_file_location("benchmark_probe_stages", PATH)
probe_stages = importlib.util.module_from_spec(spec)
spec.loader.exec_module(probe_stages)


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
