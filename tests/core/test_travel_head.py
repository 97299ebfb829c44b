"""The travel head's training: a turn of no given side ("walks in a circle") is learnt from the
turning clips, as big as theirs, beside the side-named captions the clips carry."""

import dataclasses
import json
import math
import re
import zlib

import numpy as np
import pytest
import torch

import synth
from core.data.build import DatasetBuild
from core.data.captions import mirror_caption, sideless_turn_captions
from core.data.dataset import MotionDataset
from core.denoiser import CONFIGS, PhaseDenoiser
from core.text import TextEncoder, register_text_encoder, text_encoder
from core.train.travel import SIDELESS_PER_CLIP, TravelHeadTraining, TravelTrainConfig, head_captions

SIDE = re.compile(r"\b(left|right)\b")


class LookupEncoder(TextEncoder):
    """Each distinct text its own random direction (seeded by its CRC-32): nothing carries over from
    one caption to another, so the head knows only the captions it was trained on."""

    name = "test-lookup"
    dim = 256
    max_tokens = 64

    def num_tokens(self, text):
        return len(text.split())

    def _encode(self, texts):
        rows = [torch.randn(self.dim, generator=torch.Generator().manual_seed(zlib.crc32(t.encode()))) for t in texts]
        return torch.nn.functional.normalize(torch.stack(rows), dim=-1)


register_text_encoder("test-lookup", LookupEncoder)


@pytest.fixture(scope="module")
def turning_dataset(tmp_path_factory):
    """Straight walks and walks that turn left 90 degrees in 2 s, 36 takes (and mirror images)."""
    root = tmp_path_factory.mktemp("turning")
    base = root / "src" / "Bandai-Namco-Research-Motiondataset-2"
    (base / "cfg").mkdir(parents=True)
    (base / "data").mkdir()
    contents = ("walk", "walk-turn-left")
    (base / "cfg" / "content_label.txt").write_text("".join(f"dataset-2_{c}\n" for c in contents))
    (base / "cfg" / "style_label.txt").write_text("dataset-2_normal\n")
    for k in range(36):
        cid = k % 2
        name = f"dataset-2_{contents[cid]}_normal_{k:03d}"
        synth.write(synth.bandai_like_bvh(frames=60, turn_deg=-90.0 * cid), base / "data" / f"{name}.bvh")
        (base / "data" / f"{name}.json").write_text(json.dumps({"content": cid, "style": 0}))
    list(DatasetBuild(str(root / "src"), str(root / "cache"), workers=1).run())
    return MotionDataset(str(root / "cache"))


def test_sideless_captions_name_no_side_and_stay_as_they_are_when_mirrored():
    for content in ("walk-turn-left", "walk-turn-right", "run-turn-left", "turn-right"):
        caps = sideless_turn_captions(content, "elderly", n=6, seed=3)
        assert len(set(caps)) == 6
        assert not any(SIDE.search(c) for c in caps)
        assert all(mirror_caption(c) == c for c in caps)
    assert sideless_turn_captions("walk-turn-left", "sad", 4, 1) == sideless_turn_captions("walk-turn-right", "sad", 4, 1)
    assert sideless_turn_captions("run-turn-left", "", 3)  # a source without styles: plain subjects
    assert sideless_turn_captions("walk", "normal") == []
    assert sideless_turn_captions("walk+turn-around", "") == []  # a sequence of actions turns no one way


def test_a_turning_clip_and_its_mirror_image_learn_the_same_sideless_captions(turning_dataset):
    clips = turning_dataset.clips("train", mirror=True)
    turning = [c for c in clips if c.content.startswith("walk-turn")]
    straight = [c for c in clips if c.content == "walk"]
    assert turning and straight
    by_name = {c.name: c for c in clips}
    for clip in turning:
        caps = head_captions(clip)
        assert caps[:len(clip.captions)] == tuple(clip.captions)
        extra = caps[len(clip.captions):]
        assert len(extra) == SIDELESS_PER_CLIP and not any(SIDE.search(c) for c in extra)
        twin = by_name.get(clip.name + "#mirror") or by_name.get(clip.name.split("#")[0])
        assert head_captions(twin)[len(twin.captions):] == extra
    assert all(head_captions(c) == tuple(c.captions) for c in straight)


def test_the_fitted_head_reads_a_turn_of_no_side_as_big_as_the_turning_clips(turning_dataset):
    cfg = dataclasses.replace(CONFIGS["tiny"], feature_dim=turning_dataset.layout.dim, text_encoder="test-lookup",
                              text_dim=LookupEncoder.dim)
    torch.manual_seed(0)
    text = text_encoder("test-lookup")
    training = TravelHeadTraining(turning_dataset, PhaseDenoiser(cfg), text,
                                  TravelTrainConfig(steps=2000, batch_size=64, lr=3e-3, warmup=20, val_every=1000))
    for _ in training.run():
        pass
    head = training.model.travel_head.eval()
    table = training.train_table
    turning = np.array([table.clips[i].content.startswith("walk-turn") for i in table.clip])
    real_size = float(table.rates[turning, 3].mean())
    assert math.degrees(real_size) > 30 and math.degrees(float(table.rates[~turning, 3].mean())) < 1

    # the sideless captions of a few turning train clips: learnt as big a turn as the clips', of no side
    clips = [c for c in table.clips if c.content.startswith("walk-turn")][:4]
    prompts = [p for c in clips for p in head_captions(c)[len(c.captions):]]
    emb = text.encode(prompts)
    with torch.no_grad():
        rates = head.rates(emb, emb)
    assert torch.all(rates[:, 0] == 0)  # no side named: no signed turn, by construction
    size = float(rates[:, 3].mean())
    assert abs(size - real_size) < 0.2 * real_size, (math.degrees(size), math.degrees(real_size))
    best = training.summary()["best"]
    assert best["val_sideless_real_deg_s"] > 30 and best["val_sideless_size_deg_s"] > 0

