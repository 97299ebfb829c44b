"""A deterministic stand-in for MiniLM in fast tests (``test-bow``), registered on import: hashed
words, 16-D, unit length.  Shared by the model tests' conftest and the processes they launch."""

import zlib

import torch

from core.text import TextEncoder, register_text_encoder


class BagOfWordsEncoder(TextEncoder):
    """Hashed words, 16-D, unit length."""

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
