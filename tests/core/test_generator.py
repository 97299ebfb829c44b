"""PhaseGenerator: the prompt → features path the evaluation and the synthesizer sample through."""

import dataclasses

import numpy as np
import pytest
import torch

from core.autoencoder import CONFIGS as AE_CONFIGS
from core.autoencoder import PhaseAutoencoder
from core.denoiser import CONFIGS, PhaseDenoiser
from core.errors import CheckpointError, ConfigError, PromptError
from core.generator import PhaseGenerator

TINY = dataclasses.replace(CONFIGS["tiny"], feature_dim=257, text_encoder="test-bow", text_dim=16)


@pytest.fixture(scope="module")
def generator(tiny_generator):
    return tiny_generator


def test_batches_lengths_and_seeds(generator):
    prompts = ["a person walks forward", "a person waves", "a person walks forward"]
    out = generator.generate_batch(prompts, [1, 37, 196], [0, 1, 0])
    assert [o.shape for o in out] == [(1, 257), (37, 257), (196, 257)]
    assert all(np.isfinite(o).all() for o in out)
    # Each sample depends only on its own prompt, length and seed, not on its batch.
    alone = generator("a person waves", 37, 1)
    np.testing.assert_allclose(alone, out[1], atol=1e-5)  # batched matmuls round differently
    np.testing.assert_allclose(generator("a person walks forward", 196, 0), out[2], atol=1e-5)
    assert not np.allclose(generator("a person walks forward", 196, 5), out[2])


def test_repetition_is_periodic_in_the_cycle(generator):
    z, cyc = generator.latents(["a person jogs"], [3], cycle=[1.0])  # 20 frames a period
    np.testing.assert_allclose(cyc, [1.0])
    feats = generator.decode(z, cyc, 100, loop=True)[0].numpy()
    np.testing.assert_allclose(feats[:20], feats[20:40], atol=1e-5)
    np.testing.assert_allclose(feats[:20], feats[80:100], atol=1e-5)
    # Half-frame offsets sample between frames (what frame-rate upsampling uses).
    dense = generator.decode(z, cyc, 40, step=0.5)[0].numpy()
    assert dense.shape == (40, 257)
    assert generator.predicted_cycle(["a person jogs"]).shape == (1,)


def test_bad_input(generator):
    with pytest.raises(PromptError):
        generator(" ", 10, 0)
    with pytest.raises(ConfigError, match="at least 2 frames"):
        generator.latents(["a person jogs"], [0], cycle=[0.01])
    with pytest.raises(ConfigError, match="at least 1 frame"):
        generator.decode(torch.zeros(1, 3, 8), np.ones(1), 0)
    with pytest.raises(ConfigError, match="seeds"):
        generator.latents(["a", "b"], [0])


def test_mismatched_models_are_refused(tiny_dataset):
    ae = PhaseAutoencoder(dataclasses.replace(AE_CONFIGS["tiny"], num_phases=12), np.zeros(257), np.ones(257))
    with pytest.raises(CheckpointError, match="12"):
        PhaseGenerator(PhaseDenoiser(TINY), ae)


def test_the_band_limit_is_on_by_default_and_can_be_turned_off(tiny_generator):
    from core.generator import PhaseGenerator

    import inspect

    params = inspect.signature(PhaseGenerator.__init__).parameters
    assert params["band_limit"].default is True and params["nearest"].default is False
    z = torch.randn(1, 3, tiny_generator.denoiser.config.num_phases, generator=torch.Generator().manual_seed(0))
    cycle = np.array([0.3])  # 6 frames at 20 fps: the frequency-6 phases are above half a cycle a frame
    limited = tiny_generator.decode(z, cycle, 24)
    slow = tiny_generator.decode(z, np.array([2.0]), 24)  # 40 frames a cycle: every phase is below the rate
    tiny_generator.band_limit = False
    try:
        full = tiny_generator.decode(z, cycle, 24)
        torch.testing.assert_close(tiny_generator.decode(z, np.array([2.0]), 24), slow, atol=0, rtol=0)
    finally:
        tiny_generator.band_limit = True
    assert not torch.allclose(limited, full)
