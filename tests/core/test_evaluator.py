"""The evaluator network, its checkpoint, its training loop and the generic evaluation entry point."""

import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from core.checkpoint import load_checkpoint
from core.cli import main as cli_main
from core.eval import EvalConfig, Evaluation, RetrievalGenerator, evaluate, sanity_generators
from core.evaluator import CONFIGS, Evaluator, EvaluatorConfig, movement_lengths, pad_batch
from core.errors import CheckpointError, ConfigError, GeneratorError, MotionError
from core.train.evaluator import EvaluatorTraining, TRAIN_CONFIGS, contrastive_loss, label_of, named_config

TINY = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16)
SMALL_EVAL = EvalConfig(replications=2, batch_size=4, diversity_times=6, mm_prompts=2, mm_repeats=3, mm_times=2)


def tiny_model(contents=("walk", "wave"), styles=("normal",)):
    torch.manual_seed(0)
    return Evaluator(TINY, np.zeros(257), np.ones(257), 4, contents, styles).eval()


def test_forward_shapes_and_unit_norm():
    m = tiny_model()
    x = torch.randn(3, 50, 257)
    z = m.embed_motion(x, torch.tensor([50, 20, 7]))
    assert z.shape == (3, TINY.embed_dim)
    np.testing.assert_allclose(z.norm(dim=-1).detach().numpy(), 1.0, atol=1e-5)
    t = m.embed_sentences(torch.randn(3, 16))
    assert t.shape == (3, TINY.embed_dim)
    assert movement_lengths(torch.tensor([1, 4, 7, 8, 196])).tolist() == [1, 1, 1, 2, 49]


def test_a_motion_embeds_the_same_alone_and_in_a_padded_batch():
    m = tiny_model()
    rng = np.random.default_rng(0)
    clips = [rng.standard_normal((n, 257)).astype(np.float32) for n in (13, 50, 196, 37)]
    together = m.embed_features(clips)
    for i, c in enumerate(clips):
        np.testing.assert_allclose(m.embed_features([c])[0], together[i], atol=1e-5)


def test_accepts_one_frame_to_five_times_the_default_length():
    m = tiny_model()
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 196, 5 * 196):
        e = m.embed_features([rng.standard_normal((n, 257)).astype(np.float32)])
        assert e.shape == (1, TINY.embed_dim) and np.isfinite(e).all()


def test_wrong_feature_width_and_empty_input_are_clear_errors():
    m = tiny_model()
    with pytest.raises(MotionError, match="257-D features, got 100-D"):
        m.embed_features([np.zeros((20, 100), np.float32)])
    with pytest.raises(MotionError, match="no motions"):
        pad_batch([])


def randomize(model, seed=0):
    """Every parameter and buffer random (std buffers positive): a load that skips or rounds one shows."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in model.state_dict().items():
            r = torch.randn(t.shape, generator=g, dtype=torch.float64).to(t.dtype)
            t.copy_(r.abs() + 0.5 if name.endswith("std") else r)
    return model


#: Every field off its default (asserted below), so that a field the checkpoint drops shows.
OFF_DEFAULT = EvaluatorConfig(text_encoder="test-bow", text_dim=16, conv_width=12, gru_width=10, text_width=24,
                              embed_dim=6, dropout=0.05)


@pytest.mark.parametrize("name", [*sorted(CONFIGS), "off-default"])
def test_checkpoint_round_trip_gives_identical_outputs(tmp_path, name):
    """Every named size, as it ships (MiniLM-sized text input; the text encoder itself is not needed)."""
    config = OFF_DEFAULT if name == "off-default" else CONFIGS[name]
    if name == "off-default":
        default = EvaluatorConfig()
        assert all(getattr(config, f.name) != getattr(default, f.name) for f in dataclasses.fields(config))
    m = randomize(Evaluator(config, np.zeros(257), np.ones(257), 4, ("walk", "wave", "jump"), ("normal", "old")))
    m.eval()
    rng = np.random.default_rng(2)
    clips = [rng.standard_normal((n, 257)).astype(np.float32) for n in (20, 33)]
    m.save(str(tmp_path / "ev"), card="# card\n")
    assert sorted(os.listdir(tmp_path / "ev")) == ["README.md", "config.json", "model.safetensors"]
    back = Evaluator.load(str(tmp_path / "ev"))
    assert back.config == config and not back.training
    assert (back.feature_dim, back.contact_dims, back.contents, back.styles) == \
        (257, 4, ("walk", "wave", "jump"), ("normal", "old"))
    mine, theirs = m.state_dict(), back.state_dict()
    assert theirs.keys() == mine.keys()
    for k, v in mine.items():
        assert theirs[k].dtype == v.dtype and torch.equal(theirs[k], v), k
    emb = m.embed_features(clips)
    np.testing.assert_array_equal(back.embed_features(clips), emb)
    s = torch.randn(2, config.text_dim)
    with torch.no_grad():
        torch.testing.assert_close(back.embed_sentences(s), m.embed_sentences(s), atol=0, rtol=0)
    assert back.classify(emb) == m.classify(emb)


def test_missing_or_corrupt_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        Evaluator.load(str(tmp_path / "nowhere"))
    tiny_model().save(str(tmp_path / "ev"))
    (tmp_path / "ev" / "model.safetensors").write_bytes(b"\x00" * 10)
    with pytest.raises(CheckpointError, match="corrupt"):
        Evaluator.load(str(tmp_path / "ev"))
    tiny_model().save(str(tmp_path / "ev"))
    (tmp_path / "ev" / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        Evaluator.load(str(tmp_path / "ev"))
    tiny_model().save(str(tmp_path / "ev"))
    meta = json.loads((tmp_path / "ev" / "config.json").read_text())
    (tmp_path / "ev" / "config.json").write_text(json.dumps({**meta, "kind": "autoencoder"}))
    with pytest.raises(CheckpointError, match="'autoencoder' checkpoint, not 'evaluator'"):
        Evaluator.load(str(tmp_path / "ev"))
    tiny_model().save(str(tmp_path / "ev"))
    os.remove(tmp_path / "ev" / "model.safetensors")
    with pytest.raises(CheckpointError, match="has no model.safetensors"):
        Evaluator.load(str(tmp_path / "ev"))
    # Another size under the same name: the weights do not fit.
    big = Evaluator(dataclasses.replace(TINY, gru_width=32), np.zeros(257), np.ones(257), 4, ("a",), ("b",))
    big.save(str(tmp_path / "ev"))
    meta, _ = load_checkpoint(str(tmp_path / "ev"), "evaluator")
    meta["config"]["gru_width"] = 16
    (tmp_path / "ev" / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="usable evaluator"):
        Evaluator.load(str(tmp_path / "ev"))


def test_contrastive_loss_treats_same_label_as_positive():
    # Two orthogonal pairs, similarity scale 10: as different labels the loss is nearly 0; as one label
    # each motion should be as close to the other caption as to its own, and pays for it.
    z = torch.eye(2)
    scale = torch.tensor(np.log(10.0))
    distinct = contrastive_loss(z, z, torch.tensor([0, 1]), scale)
    same = contrastive_loss(z, z, torch.tensor([0, 0]), scale)
    assert float(distinct) == pytest.approx(np.log1p(np.exp(-10.0)), abs=1e-6)
    assert float(same) == pytest.approx(0.5 * np.log1p(np.exp(-10.0)) + 0.5 * np.log1p(np.exp(10.0)), rel=1e-4)


def test_a_few_steps_overfit_a_tiny_batch(tiny_dataset):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=120, batch_size=6, lr=3e-3, val_every=1000,
                              full_clip_prob=1.0)
    training = EvaluatorTraining(tiny_dataset, dataclasses.replace(TINY, dropout=0.0), cfg)
    one_per_label = {}
    for c in training.train_clips:
        one_per_label.setdefault(label_of(c), c)
    training.train_clips = list(one_per_label.values())
    assert len(training.train_clips) == 6  # walk/wave-left/wave-right x normal/elderly
    built = training.build(dict(training.draw(np.random.default_rng(0)), broken=[]))  # the 6, none corrupted
    batch = built["x"], built["lengths"], built["s"], built["labels"]

    def loss_now():
        training.model.eval()
        x, lengths, s, labels = batch
        with torch.no_grad():
            return float(contrastive_loss(training.model.embed_motion(x, lengths),
                                          training.model.embed_sentences(s), labels, training.model.logit_scale))

    before = loss_now()
    list(training.run())
    assert before > 0.8 * np.log(6)  # untrained: about chance
    assert loss_now() < 0.5 * before


def test_training_resumes_to_the_same_model(tiny_dataset, tmp_path):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=12, val_every=6)
    straight = EvaluatorTraining(tiny_dataset, TINY, cfg)
    list(straight.run())
    resume = str(tmp_path / "resume.pt")
    first = EvaluatorTraining(tiny_dataset, TINY, dataclasses.replace(cfg, steps=12), resume_path=resume)
    for step, _ in first.run():
        if step == 6:
            break  # interrupted after the first validation wrote the resume file
    second = EvaluatorTraining(tiny_dataset, TINY, cfg, resume_path=resume)
    list(second.run())
    for k, v in straight.model.state_dict().items():
        torch.testing.assert_close(second.model.state_dict()[k], v, msg=k)


def test_named_configs():
    for name in ("tiny", "default", "paper"):
        model, train = named_config(name)
        assert model.embed_dim > 0 and train.steps > 0
    assert named_config("paper")[0].gru_width == 1024
    with pytest.raises(ConfigError, match="unknown evaluator config"):
        named_config("huge")


@pytest.fixture(scope="module")
def trained(tiny_dataset):
    training = EvaluatorTraining(tiny_dataset, TINY, TRAIN_CONFIGS["tiny"])
    list(training.run())
    return training.model


def test_real_row_on_a_tiny_split(trained, tiny_dataset):
    run = Evaluation(trained, tiny_dataset, SMALL_EVAL)
    steps = list(run.run())
    assert steps[-1] == (2, 2)
    res = run.result
    assert res["name"] == "Real" and res["samples"] == 8 and res["r_precision_samples"] == 8
    m = res["metrics"]
    for key in ("r_precision_top1", "r_precision_top3", "fid", "mm_dist", "diversity",
                "probe_content_accuracy", "probe_style_accuracy", "label_ceiling_top1"):
        assert np.isfinite(m[key]["mean"]) and m[key]["ci95"] >= 0
    assert "multimodality" not in m and "fid_test" not in m
    assert m["r_precision_top1"]["mean"] <= m["r_precision_top3"]["mean"]
    assert res["chance_r_precision"] == [0.25, 0.5, 0.75]
    # Seeded: the same config gives the same numbers.
    again = Evaluation(trained, tiny_dataset, SMALL_EVAL)
    list(again.run())
    assert again.result["metrics"] == m


def test_generic_entry_point_scores_any_generator(trained, tiny_dataset):
    calls = []

    def gen(prompt, length, seed):
        calls.append((prompt, length, seed))
        return np.zeros((length, 257), np.float32) + tiny_dataset.normalizer.mean

    res = evaluate(gen, trained, tiny_dataset, SMALL_EVAL, name="mean pose")
    assert res["name"] == "mean pose"
    assert len(calls) == 2 * (8 + 2 * 3)
    real_lengths = {len(c.features) for c in tiny_dataset.clips("test")}
    assert all(isinstance(p, str) and n in real_lengths for p, n, _ in calls[:8])
    assert len({s for _, _, s in calls}) == len(calls)  # every call its own seed
    # All the same motion (fixed length): no diversity, no multimodality.
    res = evaluate(gen, trained, tiny_dataset, dataclasses.replace(SMALL_EVAL, length=40), name="mean pose")
    m = res["metrics"]
    assert m["multimodality"]["mean"] == pytest.approx(0.0, abs=1e-6)  # it ignores the seed
    assert m["diversity"]["mean"] < 1e-3
    # The test set's own clips, fetched by caption, score like the real motion.
    real = evaluate(None, trained, tiny_dataset, SMALL_EVAL)
    retrieved = evaluate(RetrievalGenerator(tiny_dataset, "test"), trained, tiny_dataset, SMALL_EVAL)
    assert retrieved["metrics"]["fid"]["mean"] < m["fid"]["mean"]
    assert abs(retrieved["metrics"]["fid"]["mean"] - real["metrics"]["fid"]["mean"]) < 0.5 * m["fid"]["mean"]
    # Accel and Skate per content: the sample-weighted mean of the contents is the overall mean.
    by = real["by_content"]
    assert set(by) == {c.content for c in tiny_dataset.clips("test", mirror=True)}
    for key, overall in (("accel_mm", real["metrics"]["accel_mm"]["mean"]),
                         ("foot_skate_mm", real["metrics"]["foot_skate_mm"]["mean"])):
        weighted = sum(v[key] * v["samples"] for v in by.values()) / sum(v["samples"] for v in by.values())
        assert weighted == pytest.approx(overall, rel=1e-6)
    from core.eval import format_by_content

    table = format_by_content([real, m_row := res])
    assert all(c in table for c in by) and "Accel" in table and m_row["by_content"]


def test_generator_motion_objects_and_fixed_length(trained, tiny_dataset):
    clip = tiny_dataset.clips("test")[0]
    motion = tiny_dataset.motion(clip).resampled(30.0)
    seen = []

    def gen(prompt, length, seed):
        seen.append(length)
        return motion

    cfg = dataclasses.replace(SMALL_EVAL, replications=1, mm_prompts=0, length=50, score_last=10)
    res = evaluate(gen, trained, tiny_dataset, cfg)
    assert set(seen) == {50} and np.isfinite(res["metrics"]["fid"]["mean"])


def test_bad_generator_output_is_a_clear_error(trained, tiny_dataset):
    cfg = dataclasses.replace(SMALL_EVAL, replications=1, mm_prompts=0)
    with pytest.raises(GeneratorError, match="Motion or a"):
        evaluate(lambda p, n, s: [1, 2, 3], trained, tiny_dataset, cfg)
    with pytest.raises(GeneratorError, match="NaN"):
        evaluate(lambda p, n, s: np.full((n, 257), np.nan, np.float32), trained, tiny_dataset, cfg)
    with pytest.raises(GeneratorError, match=r"\(T >= 1, 257\)"):
        evaluate(lambda p, n, s: np.zeros((n, 10), np.float32), trained, tiny_dataset, cfg)


def test_sanity_rows_react(trained, tiny_dataset):
    gens = sanity_generators(tiny_dataset, "test")
    assert set(gens) == {"retrieved real", "wrong text", "jitter", "frozen", "stutter"}
    cfg = dataclasses.replace(SMALL_EVAL, replications=1, mm_prompts=0)
    fid = {k: evaluate(g, trained, tiny_dataset, cfg)["metrics"]["fid"]["mean"] for k, g in gens.items()}
    # A tiny evaluator trained for 30 steps cannot be trusted with subtle corruptions; a frozen pose
    # is gross enough. (The shipped evaluator's rows are in benchmarks/results/eval_real.json.)
    assert fid["frozen"] > fid["retrieved real"]
    assert all(np.isfinite(v) for v in fid.values())


def test_cli_train_then_eval_real(tiny_cache, tmp_path, capsys):
    out, work = tmp_path / "ev", tmp_path / "work"
    args = ["train", "evaluator", "--config", "tiny", "--set", "text_encoder=test-bow", "--set", "text_dim=16",
            "--set", "steps=6", "--dataset", tiny_cache, "--out", str(out), "--work", str(work)]
    assert cli_main(args) == 0
    card = (out / "README.md").read_text()
    assert "non-commercial" in card and "--config tiny" in card and "Training time" in card
    assert os.path.exists(work / "resume.pt")
    result = tmp_path / "eval_real.json"
    assert cli_main(["eval", "real", "--evaluator", str(out), "--dataset", tiny_cache, "--replications", "2",
                     "--batch-size", "4", "--diversity-times", "6", "--out", str(result)]) == 0
    printed = capsys.readouterr().out
    assert "Real" in printed and "chance 0.250 / 0.500 / 0.750" in printed
    report = json.loads(result.read_text())
    assert report["real"]["name"] == "Real" and len(report["checks"]) == 5
    assert cli_main(["train", "evaluator", "--config", "tiny", "--set", "nope=1", "--dataset", tiny_cache,
                     "--out", str(out)]) == 2
    assert "bad override" in capsys.readouterr().err
    assert cli_main(["eval", "real", "--evaluator", str(tmp_path / "missing"), "--dataset", tiny_cache]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_corrupted_negatives():
    from core.train.evaluator import corrupt

    rng = np.random.default_rng(0)
    w = np.cumsum(rng.standard_normal((40, 257)), axis=0).astype(np.float32)
    kinds = set()
    for _ in range(30):
        c = corrupt(w, np.ones(257, np.float32), rng)
        assert c.shape == w.shape and not np.array_equal(c, w)
        kinds.add("frozen" if (np.diff(c, axis=0) == 0).all(1).sum() > 5 else
                  "pops" if np.isin(c[:, 0], w[:, 0]).all() else "jitter")
    assert kinds == {"frozen", "pops", "jitter"}
    # Negatives only ever lower a text's match probability.
    z = torch.eye(2)
    scale = torch.tensor(np.log(10.0))
    plain = contrastive_loss(z, z, torch.tensor([0, 1]), scale)
    harder = contrastive_loss(z, z, torch.tensor([0, 1]), scale, negatives=torch.eye(2))
    assert float(harder) > float(plain)


def test_a_style_two_corpora_name_differently_is_one_class():
    # Dataset 1's "old" is dataset 2's "elderly": the same captions, so one contrastive label and
    # one probe class; other styles stay apart.
    from core.data.captions import canonical_style
    from core.data.dataset import Clip
    from core.train.evaluator import label_of, probe_label

    def clip(style):
        return Clip("c", "train", "walk", style, ("an old man walks forward",), np.zeros((4, 257), np.float32), ())

    assert label_of(clip("old")) == label_of(clip("elderly")) == "walk|elderly"
    assert probe_label(clip("masculinity"), "style") == probe_label(clip("masculine"), "style") == "masculine"
    assert label_of(clip("tired")) != label_of(clip("exhausted"))
    assert probe_label(clip("old"), "content") == "walk"
    assert canonical_style("happy") == "happy" and canonical_style("") == ""


def test_classify_names_a_style_by_its_one_name():
    # an evaluator whose probe has dataset 1's "old" as a class (the shipped one does) answers "elderly"
    m = tiny_model(styles=("old", "masculinity", "normal"))
    assert m.known_styles == {"elderly", "masculine", "normal"}
    emb = np.random.default_rng(0).normal(size=(64, TINY.embed_dim)).astype(np.float32)
    with torch.no_grad():
        raw = m.probe_style(torch.as_tensor(emb)).argmax(-1).tolist()
    _, styles = m.classify(emb)
    assert 0 in raw  # the probe picks its "old" class for some rows...
    assert [s for s, r in zip(styles, raw) if r == 0] == ["elderly"] * raw.count(0)  # ...named "elderly"
    assert set(styles) <= {"elderly", "masculine", "normal"}



def test_the_card_says_which_weights_were_kept(tiny_dataset):
    from core.train.evaluator import model_card

    best = {"step": 40, "val_loss": 1.5, "r_precision": [0.5, 0.7, 0.8]}
    for keep, line in (("best", "- Selected on the val split at step 40 (lowest contrastive loss 1.500)"),
                       ("last", "- The last weights kept (step 40; on the val split) (contrastive loss 1.500)")):
        summary = {"best": best, "seconds": 60.0, "train_clips": 40, "val_clips": 4,
                   "train_config": {"keep": keep, "steps": 40, "batch_size": 8}}
        assert line in model_card(summary, tiny_dataset, "python -m core train evaluator", "tiny")
