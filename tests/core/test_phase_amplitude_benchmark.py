"""The damping measure (benchmarks/phase_amplitude.py): a diffusion that samples a clip's own phases
scores ratio 1 for every content, one that samples them at half amplitude scores 0.5."""

import numpy as np
import torch

from core.phase import latent_from_phases

from benchmark_modules import load_benchmark

phase_amplitude = load_benchmark("phase_amplitude")


class Encoder:
    """Phases of a segment from its features: amplitude the mean absolute feature (per phase)."""

    mean = torch.zeros(1)  # the device the benchmark's encoding runs on

    def normalize(self, x):
        return x

    def encode(self, features, t_s, t_e):
        seg = features[:, int(t_s[0]): int(t_e[0]) + 1].float()
        a = seg.abs().mean() * torch.linspace(0.5, 1.5, 8)[None]
        return {"a": a, "p": torch.full_like(a, 0.1), "o": torch.zeros_like(a)}


class Generator:
    """Samples, for a clip's caption, that clip's encoded phases times ``scale``."""

    fps = 20.0

    def __init__(self, clips, scale: float):
        self.autoencoder = Encoder()
        self.by_caption = {}
        for c in clips:
            t_s, t_e = c.segments[0]
            X = self.autoencoder.encode(torch.as_tensor(np.array(c.features))[None], torch.tensor([t_s]),
                                        torch.tensor([t_e]))
            self.by_caption[c.captions[0]] = latent_from_phases(X)[0] * scale

    def latents(self, prompts, seeds):
        return torch.stack([self.by_caption[p] for p in prompts]), None


def test_a_damped_diffusion_scores_its_damping_and_a_faithful_one_none(tiny_dataset):
    clips = [c for c in tiny_dataset.clips("train", mirror=False)]
    contents = {c.content for c in clips}
    faithful = phase_amplitude.amplitude_table(Generator(clips, 1.0), clips, per_content=3)
    damped = phase_amplitude.amplitude_table(Generator(clips, 0.5), clips, per_content=3)
    assert set(faithful) == set(damped) == contents
    for content in contents:
        assert faithful[content]["ratio"] == 1.0
        assert damped[content]["ratio"] == 0.5
        assert damped[content]["encoded_sum_a"] == faithful[content]["encoded_sum_a"] > 0
        assert 1 <= damped[content]["clips"] <= 3
