"""Fixtures for the model tests: a small synthetic dataset cache and a test text encoder."""

import zlib

import numpy as np
import pytest
import torch

import synth
from core.data.build import DatasetBuild
from core.data.dataset import MotionDataset
from core.text import TextEncoder, register_text_encoder


class BagOfWordsEncoder(TextEncoder):
    """A deterministic stand-in for MiniLM in fast tests: hashed words, 16-D, unit length."""

    name = "test-bow"
    dim = 16
    max_tokens = 64

    def num_tokens(self, text):
        return len(text.split())

    def _encode(self, texts):
        out = torch.zeros(len(texts), self.dim)
        for i, t in enumerate(texts):
            for w in t.lower().split():
                h = zlib.crc32(w.encode())
                out[i, h % self.dim] += 1.0 if (h >> 8) % 2 else -1.0
        return torch.nn.functional.normalize(out + 1e-3, dim=-1)


register_text_encoder("test-bow", BagOfWordsEncoder)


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
