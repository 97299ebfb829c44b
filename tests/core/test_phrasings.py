"""Prompts read as the nearest of the captions a diffusion trained on (core.phrasings)."""

import dataclasses
import json

import pytest
import torch

from core.autoencoder import CONFIGS as AE_CONFIGS
from core.autoencoder import PhaseAutoencoder
from core.denoiser import CONFIGS, PhaseDenoiser
from core.errors import CheckpointError
from core.generator import PhaseGenerator
from core.phrasings import Phrasings
from core.text import text_encoder

TINY = dataclasses.replace(CONFIGS["tiny"], feature_dim=257, text_encoder="test-bow", text_dim=16)


def test_nearest_is_the_most_similar_and_snap_takes_its_embedding():
    emb = torch.tensor([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]])
    bank = Phrasings.build(["a", "b", "c"], emb)
    torch.testing.assert_close(bank.embeddings.norm(dim=1), torch.ones(3))  # normalised when built
    q = torch.tensor([[0.1, 0.9, 0.2], [0.0, 0.1, -5.0], [3.0, 0.0, 2.9]])
    idx, sim = bank.nearest(q)
    assert idx.tolist() == [1, 1, 0]  # the second: away from "c", a little towards "b"; the last: 3.0 > 2.9
    assert sim[0] == pytest.approx(0.9 / q[0].norm().item(), rel=1e-5)
    torch.testing.assert_close(bank.snap(q), bank.embeddings[[1, 1, 0]])
    assert bank.texts_of(q) == ["b", "b", "a"]
    with pytest.raises(CheckpointError, match="other text encoder"):
        bank.nearest(torch.ones(1, 4))
    with pytest.raises(CheckpointError, match="do not fit"):
        Phrasings.build(["a"], emb)


def _bank(texts):
    return Phrasings.build(texts, text_encoder("test-bow").encode(texts))


def test_the_phrasings_round_trip_with_the_checkpoint_and_half_of_them_is_refused(tmp_path):
    model = PhaseDenoiser(TINY)
    model.phrasings = _bank(["a person walks", "an old man waves", "someone runs fast"])
    model.save(str(tmp_path / "d"))
    meta = json.loads((tmp_path / "d" / "config.json").read_text())
    assert meta["phrasings"] == list(model.phrasings.texts)
    back = PhaseDenoiser.load(str(tmp_path / "d"))
    assert back.phrasings.texts == model.phrasings.texts and "phrasings" not in back.meta
    torch.testing.assert_close(back.phrasings.embeddings, model.phrasings.embeddings, atol=2e-3, rtol=0)
    back.save(str(tmp_path / "again"))  # a loaded model saves its phrasings again
    assert PhaseDenoiser.load(str(tmp_path / "again")).phrasings.texts == model.phrasings.texts
    plain = PhaseDenoiser(TINY)
    plain.save(str(tmp_path / "plain"))
    assert PhaseDenoiser.load(str(tmp_path / "plain")).phrasings is None  # older checkpoints: none
    # the texts without their embeddings (or the reverse) is a broken checkpoint
    broken = json.loads((tmp_path / "plain" / "config.json").read_text())
    broken["phrasings"] = ["a person walks"]
    (tmp_path / "plain" / "config.json").write_text(json.dumps(broken))
    with pytest.raises(CheckpointError, match="half of its phrasings"):
        PhaseDenoiser.load(str(tmp_path / "plain"))
    del meta["phrasings"]
    (tmp_path / "d" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="half of its phrasings"):
        PhaseDenoiser.load(str(tmp_path / "d"))


def test_the_generator_reads_a_prompt_as_typed_or_as_its_nearest_caption(tiny_dataset):
    torch.manual_seed(0)
    ae = PhaseAutoencoder(AE_CONFIGS["tiny"],
                          tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std, tiny_dataset.skeleton).eval()
    model = PhaseDenoiser(TINY).eval()
    texts = ["a person walks forward", "an elderly person waves", "a person runs"]
    model.phrasings = _bank(texts)
    gen, literal = PhaseGenerator(model, ae, nearest=True), PhaseGenerator(model, ae)
    prompts = ["an elderly man slowly waves", "a person runs"]
    assert gen.understood(prompts) == ["an elderly person waves", "a person runs"]
    torch.testing.assert_close(gen.embed(prompts), model.phrasings.embeddings[[1, 2]])
    own = text_encoder("test-bow").encode(prompts)
    torch.testing.assert_close(literal.embed(prompts), own)
    assert literal.understood(prompts) == [None, None]
    assert (gen.reads_as, literal.reads_as) == ("nearest training caption", "typed")
    assert gen.reading(True) is gen and gen.reading(False).understood(prompts) == [None, None]
    assert literal.reading(True).understood(prompts)[0] == "an elderly person waves"
    assert gen.reading(False).denoiser is model and gen.nearest  # a copy sharing the models
    assert not torch.allclose(gen.embed(prompts[:1]), own[:1])  # a free phrasing moves; a caption stays
    from core.synthesis import Segment, SynthesisOptions, generate

    result = generate([Segment(prompts[0], 1.0)], SynthesisOptions(fps=20.0, seed=0), gen)
    assert result.segments[0]["understood"] == "an elderly person waves"
    from core.cli import segment_lines

    assert "read as 'an elderly person waves'" in segment_lines(result)[0]
    model.phrasings = None  # a model without them reads prompts as typed
    assert PhaseGenerator(model, ae, nearest=True).understood(prompts) == [None, None]


def test_training_stores_its_captions_and_the_command_adds_them_to_older_checkpoints(tiny_cache, tiny_dataset,
                                                                                   tmp_path, capsys):
    from core.cli import main as cli_main
    from core.train.diffusion import trained_captions

    torch.manual_seed(0)
    PhaseAutoencoder(AE_CONFIGS["tiny"], tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std,
                     tiny_dataset.skeleton).save(str(tmp_path / "ae"))
    out = tmp_path / "diff"
    args = ["train", "diffusion", "--config", "tiny", "--set", "train.steps=2", "--set", "val_every=2",
            "--set", "model.text_encoder=test-bow", "--set", "text_dim=16", "--autoencoder", str(tmp_path / "ae"),
            "--dataset", tiny_cache, "--out", str(out), "--work", str(tmp_path / "work")]
    assert cli_main(args) == 0
    model = PhaseDenoiser.load(str(out))
    mirror = model.meta["training"]["train_config"]["mirror"]
    want = trained_captions(tiny_dataset.clips("train", mirror=mirror))
    assert list(model.phrasings.texts) == want and len(want) > 4
    torch.testing.assert_close(model.phrasings.embeddings, text_encoder("test-bow").encode(want), atol=2e-3, rtol=0)
    assert f"the {len(want)} captions it trained on" in (out / "README.md").read_text()
    # an older checkpoint, saved without them, gets them from the command, the rest of it unchanged
    model.phrasings = None
    model.save(str(tmp_path / "old"), card=(out / "README.md").read_text().replace("- Phrasings:", "- Was:"),
               extra=model.meta)
    assert PhaseDenoiser.load(str(tmp_path / "old")).phrasings is None
    assert cli_main(["phrasings", "--diffusion", str(tmp_path / "old"), "--dataset", tiny_cache]) == 0
    assert f"{len(want)} phrasings stored" in capsys.readouterr().out
    added = PhaseDenoiser.load(str(tmp_path / "old"))
    assert list(added.phrasings.texts) == want
    assert added.meta["training"] == model.meta["training"]
    assert all(torch.equal(a, b) for a, b in zip(added.state_dict().values(), model.state_dict().values()))
    card = (tmp_path / "old" / "README.md").read_text()
    assert "added by `python -m core phrasings --diffusion" in card
    assert card.index("- Phrasings:") < card.index("## Files")  # in the training record, not after the files
