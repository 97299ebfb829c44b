"""Fixtures for the model tests: a small synthetic dataset cache and a test text encoder."""

import numpy as np
import pytest
import torch

import synth
from core.data.build import DatasetBuild
from core.data.dataset import MotionDataset
from stub_text import BagOfWordsEncoder  # noqa: F401  (registers "test-bow")


@pytest.fixture(scope="session")
def tiny_cache(tmp_path_factory):
    """48 synthetic clips: 2 contents x 2 styles x 12 takes; 4 val and 4 test clips."""
    root = tmp_path_factory.mktemp("tinyds")
    synth.bandai_folder(root / "src", takes=48, styles=("normal", "elderly"))
    list(DatasetBuild(str(root / "src"), str(root / "cache"), workers=1).run())
    return str(root / "cache")


@pytest.fixture(scope="session")
def tiny_dataset(tiny_cache):
    return MotionDataset(tiny_cache)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="session")
def tiny_generator(tiny_dataset):
    """A PhaseGenerator of small random models on the tiny dataset's rig (fast; the plumbing, not quality)."""
    import dataclasses

    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.autoencoder import PhaseAutoencoder
    from core.denoiser import CONFIGS, PhaseDenoiser
    from core.generator import PhaseGenerator

    torch.manual_seed(0)
    ae = PhaseAutoencoder(AE_CONFIGS["tiny"], tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std,
                          tiny_dataset.skeleton).eval()
    cfg = dataclasses.replace(CONFIGS["tiny"], feature_dim=257, text_encoder="test-bow", text_dim=16)
    return PhaseGenerator(PhaseDenoiser(cfg).eval(), ae, fps=20.0)
