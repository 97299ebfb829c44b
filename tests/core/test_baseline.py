"""The MDM-style motion-space baseline (issue 20): denoiser, process on frames, checkpoint, sampler,
training, the evaluation protocol (and its length experiment), the command line."""

import dataclasses
import json
import os

import numpy as np
import pytest
import torch

from core.baseline import CONFIGS, BaselineConfig, BaselineGenerator, MotionDiffusion
from core.cli import main as cli_main
from core.denoiser import CONFIGS as PHASE_CONFIGS
from core.denoiser import PhaseDenoiser
from core.diffusion import DiffusionProcess
from core.errors import CheckpointError, ConfigError, PromptError
from core.eval import EvalConfig, RetrievalGenerator, evaluate
from core.evaluator import CONFIGS as EVALUATOR_CONFIGS
from core.evaluator import Evaluator
from core.train.baseline import TRAIN_CONFIGS, BaselineTrainConfig, BaselineTraining, named_config, window_batch
from core.train.losses import masked_velocity_mse

TINY = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16)
TINY_TRAIN = TRAIN_CONFIGS["tiny"]
D = TINY.feature_dim


def tiny_model(ema_decay=0.0, mean=None, std=None, seed=0, **kw):
    torch.manual_seed(seed)
    return MotionDiffusion(dataclasses.replace(TINY, **kw), mean, std, ema_decay=ema_decay).eval()


def inputs(B, T, seed=0):
    """Noisy frames ``(B, T, D)``, step indices ``(B,)`` and text embeddings ``(B, 16)``."""
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, T, D, generator=g), torch.randint(0, TINY.diffusion_steps, (B,), generator=g),
            torch.randn(B, TINY.text_dim, generator=g))


def tiny_evaluator(dataset):
    """An untrained tiny evaluator: a fixed random embedding, enough to run the protocol."""
    torch.manual_seed(0)
    cfg = dataclasses.replace(EVALUATOR_CONFIGS["tiny"], text_encoder="test-bow", text_dim=16)
    contacts = dataset.layout.slices["contacts"]
    return Evaluator(cfg, dataset.normalizer.mean, dataset.normalizer.std, contacts.stop - contacts.start,
                     ("walk", "run"), ("normal", "elderly")).eval()


# --- the denoiser ------------------------------------------------------------------

@pytest.mark.parametrize("T", [1, 7, 64, 150])
def test_forward_gives_a_frame_per_frame_at_any_length(T):
    model = tiny_model()
    x, n, text = inputs(2, T)
    out = model.denoiser(x, n, text, torch.ones(2, dtype=torch.bool))
    assert out.shape == (2, T, D) and torch.all(torch.isfinite(out))  # 150 > max_frames=64: positions are sinusoids


def test_dropped_text_uses_the_learned_null():
    model = tiny_model()
    x, n, text = inputs(3, 10)
    mask = torch.tensor([True, False, True])
    a = model.denoiser(x, n, text, mask)
    b = model.denoiser(x, n, text + 1.0, mask)
    assert torch.equal(a[1], b[1])  # the dropped row never reads its embedding
    assert not torch.allclose(a[0], b[0]) and not torch.allclose(a[2], b[2])
    none = model.denoiser(x, n, text, torch.zeros(3, dtype=torch.bool))
    assert torch.allclose(none[1], a[1]) and not torch.allclose(none[0], a[0])


def test_padding_is_invisible_to_the_real_frames():
    model = tiny_model()
    x, n, text = inputs(2, 30)
    on = torch.ones(2, dtype=torch.bool)
    mask = torch.ones(2, 30, dtype=torch.bool)
    mask[0, 20:] = False
    out = model.denoiser(x, n, text, on, frame_mask=mask)
    alone = model.denoiser(x[:1, :20], n[:1], text[:1], on[:1])
    torch.testing.assert_close(out[0, :20], alone[0], atol=1e-5, rtol=1e-5)
    junk = x.clone()
    junk[0, 20:] = 1e3  # what the padding holds does not matter
    torch.testing.assert_close(model.denoiser(junk, n, text, on, frame_mask=mask)[:, :20], out[:, :20],
                               atol=1e-5, rtol=1e-5)
    full = model.denoiser(x[1:], n[1:], text[1:], on[1:])
    torch.testing.assert_close(out[1], full[0], atol=1e-5, rtol=1e-5)


def test_configs_are_checked_and_named():
    model, train = named_config("tiny")
    assert model is CONFIGS["tiny"] and train is TRAIN_CONFIGS["tiny"]
    default, paper = CONFIGS["default"], CONFIGS["paper"]
    ours = PHASE_CONFIGS["default"]  # the comparison is of the representation: the same network sizes
    for field in ("width", "layers", "heads", "ff_mult", "dropout", "text_encoder", "text_dim", "schedule",
                  "diffusion_steps", "guidance", "sample_steps", "feature_dim"):
        assert getattr(default, field) == getattr(ours, field), field
    assert default.max_frames == 196
    assert (paper.layers, paper.width, paper.text_encoder, paper.text_dim) == (8, 512, "clip", 512)
    with pytest.raises(ConfigError, match="unknown baseline config 'huge'"):
        named_config("huge")
    with pytest.raises(ConfigError, match="heads=3 must divide width=32"):
        BaselineConfig(width=32, heads=3)
    with pytest.raises(ConfigError, match="schedule must be one of"):
        BaselineConfig(schedule="quadratic")
    with pytest.raises(ConfigError, match="text_drop"):
        BaselineTrainConfig(text_drop=1.5)
    with pytest.raises(ConfigError, match=r"\(257,\)"):
        MotionDiffusion(TINY, np.zeros(10), np.ones(10))


# --- the process on frames ---------------------------------------------------------

def test_the_process_works_row_by_row_on_frames():
    process = DiffusionProcess.from_config(TINY)
    x0, _, text = inputs(3, 12)
    noise = torch.randn(3, 12, D, generator=torch.Generator().manual_seed(1))
    n = torch.tensor([0, 20, 49])
    xt = process.q_sample(x0, n, noise)
    for i in range(3):
        ab = float(process.schedule.alpha_bar[n[i]])
        torch.testing.assert_close(xt[i], ab ** 0.5 * x0[i] + (1 - ab) ** 0.5 * noise[i])
    # The masked x0 MSE is the mean over the real frames alone.
    mask = torch.ones(3, 12, dtype=torch.bool)
    mask[0, 5:] = False

    def zero(xt, n, **cond):
        return torch.zeros_like(xt)

    out = process.training_losses(zero, x0, n, noise, {}, mask=mask)
    want = torch.cat([x0[0, :5].flatten(), x0[1:].flatten()]).pow(2).mean()
    torch.testing.assert_close(out["latent"], want)
    torch.testing.assert_close(process.training_losses(zero, x0, n, noise, {})["latent"], x0.pow(2).mean())

    # The guided sampler ends on the prediction: a net that always predicts c gives c, guidance or not.
    class Constant(torch.nn.Module):
        config = TINY

        def forward(self, xt, n, text, text_mask, pose, pose_mask, cycle):
            assert xt.shape[1:] == (12, D) and pose.shape == (len(xt), D) and not pose_mask.any()
            return torch.full_like(xt, 0.25)

    x = process.sample(Constant(), noise, text, torch.ones(3), None, 2.5, 5)
    torch.testing.assert_close(x, torch.full_like(x, 0.25))


# --- the checkpoint ----------------------------------------------------------------

def randomised_with_ema(seed=0):
    """A tiny model whose EMA differs from its raw weights, with real-looking statistics."""
    g = torch.Generator().manual_seed(seed)
    model = tiny_model(ema_decay=0.5, mean=torch.randn(D, generator=g), std=torch.rand(D, generator=g) + 0.5)
    with torch.no_grad():
        for p in model.denoiser.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=g))
    model.update_ema()
    return model


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    model = randomised_with_ema()
    assert not torch.equal(model.ema.frame_out.weight, model.denoiser.frame_out.weight)
    model.save(str(tmp_path / "m"), card="# card\n", extra={"note": 1})
    back = MotionDiffusion.load(str(tmp_path / "m"))
    assert back.config == model.config and back.ema is None and back.meta["note"] == 1
    assert back.meta["kind"] == "baseline" and (tmp_path / "m" / "README.md").read_text() == "# card\n"
    assert torch.equal(back.feature_mean, model.feature_mean) and torch.equal(back.feature_std, model.feature_std)
    x, n, text = inputs(2, 9)
    on = torch.tensor([True, False])
    with torch.no_grad():  # (with gradients the transformer takes another, not bitwise equal, path)
        assert torch.equal(back.denoiser(x, n, text, on), model.sampling_net(x, n, text, on))  # the EMA was saved
    a = BaselineGenerator(model).generate_batch(["a person walks", "a person waves"], [8, 8], [1, 2])
    b = BaselineGenerator(back).generate_batch(["a person walks", "a person waves"], [8, 8], [1, 2])
    assert all(np.array_equal(u, v) for u, v in zip(a, b))


def test_missing_corrupt_or_mismatched_checkpoints_are_refused(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        MotionDiffusion.load(str(tmp_path / "nothing"))
    folder = tmp_path / "m"
    tiny_model().save(str(folder))
    config = json.loads((folder / "config.json").read_text())

    def rewrite(**changes):
        (folder / "config.json").write_text(json.dumps({**config, "config": {**config["config"], **changes}}))

    rewrite(width=64)
    with pytest.raises(CheckpointError, match="the config and the weights disagree"):
        MotionDiffusion.load(str(folder))
    rewrite(heads=3)
    with pytest.raises(CheckpointError, match="heads=3 must divide"):
        MotionDiffusion.load(str(folder))
    rewrite(sharpness=2)
    with pytest.raises(CheckpointError, match="sharpness"):
        MotionDiffusion.load(str(folder))
    rewrite()
    MotionDiffusion.load(str(folder))  # restored
    data = bytearray((folder / "model.safetensors").read_bytes())
    data[-8:] = b"\x00" * 8
    (folder / "model.safetensors").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="corrupt"):
        MotionDiffusion.load(str(folder))
    (folder / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="has no model.safetensors"):
        MotionDiffusion.load(str(folder))
    PhaseDenoiser(dataclasses.replace(PHASE_CONFIGS["tiny"], text_encoder="test-bow", text_dim=16)).save(
        str(tmp_path / "phase"))
    with pytest.raises(CheckpointError, match="not 'baseline'"):
        MotionDiffusion.load(str(tmp_path / "phase"))


# --- sampling ----------------------------------------------------------------------

def test_a_net_that_predicts_zero_samples_the_mean_pose():
    g = torch.Generator().manual_seed(3)
    model = tiny_model(mean=torch.randn(D, generator=g), std=torch.rand(D, generator=g) + 0.5)
    with torch.no_grad():
        model.denoiser.frame_out.weight.zero_()
        model.denoiser.frame_out.bias.zero_()
    feats = BaselineGenerator(model)("a person walks forward", 13, 0)
    assert feats.shape == (13, D) and feats.dtype == np.float32
    np.testing.assert_allclose(feats, np.broadcast_to(model.feature_mean.numpy(), (13, D)), atol=1e-6)


def test_seeds_make_samples_and_batches_do_not_matter():
    gen = BaselineGenerator(randomised_with_ema(), guidance=2.0, steps=4)
    one = gen("a person walks forward", 20, 7)
    assert one.shape == (20, D) and one.dtype == np.float32 and np.isfinite(one).all()
    assert np.array_equal(one, gen("a person walks forward", 20, 7))
    assert not np.allclose(one, gen("a person walks forward", 20, 8))
    batch = gen.generate_batch(["a person waves", "a person walks forward", "a person runs"], [11, 20, 11], [1, 7, 2],
                               chunk=1)
    assert [b.shape for b in batch] == [(11, D), (20, D), (11, D)]
    np.testing.assert_allclose(batch[1], one, atol=1e-5)  # its own seed, whatever else is in the batch
    together = gen.generate_batch(["a person waves", "a person runs"], [11, 11], [1, 2])
    np.testing.assert_allclose(together[0], batch[0], atol=1e-5)
    assert gen.generate_batch([], [], []) == []
    with pytest.raises(ConfigError, match="frames"):
        gen("a person walks", 0, 0)
    with pytest.raises(ConfigError, match="seed"):
        gen("a person walks", 10, -1)
    with pytest.raises(PromptError, match="empty"):
        gen("   ", 10, 0)
    with pytest.raises(ConfigError, match="one of each"):
        gen.generate_batch(["a", "b"], [10], [0, 1])
    with pytest.raises(ConfigError, match="guidance"):
        BaselineGenerator(tiny_model(), guidance=-1.0)
    with pytest.raises(ConfigError, match="16-D text embeddings"):
        BaselineGenerator(tiny_model(), text=_wide_encoder())


def _wide_encoder():
    from core.text import TextEncoder

    class Wide(TextEncoder):
        name, dim, max_tokens = "wide", 32, 8

    return Wide()


# --- training ----------------------------------------------------------------------

def test_windows_are_crops_of_their_clips(tiny_dataset):
    clips = tiny_dataset.clips("train")
    rows = list(range(len(clips)))
    x, mask, spans = window_batch(clips, rows, np.random.default_rng(0), min_frames=25, max_frames=40)
    assert x.shape[0] == len(rows) and x.shape[1] == max(n for _, n in spans) and mask.shape == x.shape[:2]
    for j, (a, n) in enumerate(spans):
        T = len(clips[j].features)
        assert min(25, T) <= n <= min(T, 40) and 0 <= a <= T - n
        assert int(mask[j].sum()) == n and bool(mask[j, :n].all())
        np.testing.assert_array_equal(x[j, :n].numpy(), clips[j].features[a:a + n])
        assert not x[j, n:].any()
    assert len({n for _, n in spans}) > 3  # lengths vary


def test_velocity_term_known_answer():
    target = torch.zeros(2, 5, 3)
    pred = torch.arange(5.0)[None, :, None].expand(2, 5, 3) * 0.5  # a step of 0.5 a frame
    mask = torch.ones(2, 5, dtype=torch.bool)
    assert float(masked_velocity_mse(pred, target, mask)) == pytest.approx(0.25)
    pred = pred.clone()
    pred[1, 4] = 100.0  # a padded frame's pair does not count
    mask[1, 4] = False
    assert float(masked_velocity_mse(pred, target, mask)) == pytest.approx(0.25)


def training(dataset, **kw):
    return BaselineTraining(dataset, TINY, dataclasses.replace(TINY_TRAIN, **kw))


def test_length_buckets_give_the_loss_of_one_padded_batch(tiny_dataset):
    run = training(tiny_dataset, velocity_weight=0.5)
    net = run.model.denoiser.eval()  # no dropout: the passes see the same function
    with torch.no_grad():
        one = run.losses(net, run._val_batch, buckets=1)
        split = run.losses(net, run._val_batch, buckets=3)
    assert set(one) == {"x0", "velocity", "loss"}
    for key in one:
        torch.testing.assert_close(split[key], one[key], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(one["loss"], one["x0"] + 0.5 * one["velocity"])


@pytest.fixture(scope="module")
def trained(tiny_dataset):
    """The tiny config trained 60 steps on the tiny dataset, with its val loss before training."""
    run = training(tiny_dataset, steps=60, val_every=20, lr=3e-3, warmup=5)
    with torch.no_grad():
        before = float(run.losses(run.model.denoiser.eval(), run._val_batch)["x0"])
    steps = list(run.run())
    return run, before, steps


def test_training_loss_falls(trained):
    run, before, steps = trained
    assert steps[0] == (0, 60) and steps[-1] == (60, 60)
    with torch.no_grad():
        after = float(run.losses(run.model.sampling_net, run._val_batch)["x0"])
    assert after < 0.6 * before, (before, after)
    history = [h["loss"] for h in run.history]
    assert len(history) == 3 and history[-1] < history[0]
    summary = run.summary()
    assert summary["train_clips"] == 80 and summary["val_clips"] == 4 and summary["ema_used"] in (True, False)
    assert summary["best"]["step"] in (20, 40, 60)


def test_the_baseline_is_scored_by_core_eval(trained, tiny_dataset):
    run, _, _ = trained
    config = EvalConfig(replications=1, batch_size=4, diversity_times=6, mm_prompts=2, mm_repeats=2, mm_times=2)
    result = evaluate(BaselineGenerator(run.model), tiny_evaluator(tiny_dataset), tiny_dataset, config)
    assert result["name"] == "MDM baseline" and result["samples"] == 8
    for key in ("r_precision_top1", "fid", "fid_test", "diversity", "multimodality", "accel_mm", "foot_skate_mm"):
        assert np.isfinite(result["metrics"][key]["mean"]), key


# --- the length experiment: only the last window is scored ---------------------------

def test_length_evaluation_scores_only_the_last_window(tiny_dataset):
    W = 16
    evaluator = tiny_evaluator(tiny_dataset)
    real = RetrievalGenerator(tiny_dataset, "test")
    mean, std = tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std

    def garbage(n, seed):
        rng = np.random.default_rng(seed + 1)
        return (mean + 5 * std * rng.standard_normal((n, len(mean)))).astype(np.float32)

    def window_only(prompt, length, seed):
        return real(prompt, W, seed)

    def garbage_then_real(prompt, length, seed):
        assert length == 3 * W
        return np.concatenate([garbage(length - W, seed), real(prompt, W, seed)])

    def real_then_garbage(prompt, length, seed):
        return np.concatenate([real(prompt, W, seed), garbage(length - W, seed)])

    cfg = EvalConfig(replications=2, batch_size=4, diversity_times=6, mm_prompts=0, length=3 * W, score_last=W)
    rows = {g.__name__: evaluate(g, evaluator, tiny_dataset, cfg)["metrics"]
            for g in (window_only, garbage_then_real, real_then_garbage)}
    for key, value in rows["window_only"].items():  # the garbage before the last window is never seen
        assert rows["garbage_then_real"][key]["mean"] == pytest.approx(value["mean"], rel=1e-6, abs=1e-9), key
    assert rows["real_then_garbage"]["fid"]["mean"] > 2 * rows["window_only"]["fid"]["mean"]
    assert rows["real_then_garbage"]["accel_mm"]["mean"] > 2 * rows["window_only"]["accel_mm"]["mean"]
    # Scoring whole motions, the garbage counts.
    whole = dataclasses.replace(cfg, score_last=None)
    assert evaluate(garbage_then_real, evaluator, tiny_dataset, whole)["metrics"]["fid"]["mean"] > \
        2 * evaluate(window_only, evaluator, tiny_dataset, whole)["metrics"]["fid"]["mean"]


def test_a_length_multiple_asks_k_times_each_real_window_and_scores_its_last(tiny_dataset):
    evaluator = tiny_evaluator(tiny_dataset)
    real = RetrievalGenerator(tiny_dataset, "test")
    asked = []

    def lead_in_then_real(prompt, length, seed):  # the real window, after (k - 1) windows of garbage
        n = length // 3
        asked.append((length, n))
        rng = np.random.default_rng(seed)
        out = real(prompt, n, seed)
        return np.concatenate([rng.standard_normal((length - n, out.shape[1])).astype(np.float32) * 9, out])

    def plain(prompt, length, seed):
        return real(prompt, length, seed)

    base = EvalConfig(replications=1, batch_size=4, diversity_times=6, mm_prompts=0)
    three = dataclasses.replace(base, length_multiple=3)
    a = evaluate(lead_in_then_real, evaluator, tiny_dataset, three)["metrics"]
    b = evaluate(plain, evaluator, tiny_dataset, base)["metrics"]
    assert all(length == 3 * n for length, n in asked) and len({n for _, n in asked}) > 1  # per sample
    for key in ("fid", "r_precision_top3", "mm_dist"):  # only the last window of each is seen
        assert a[key]["mean"] == pytest.approx(b[key]["mean"], rel=1e-6, abs=1e-9), key
    with pytest.raises(ConfigError, match="without length"):
        EvalConfig(length=10, length_multiple=3)
    with pytest.raises(ConfigError, match="whole number"):
        EvalConfig(length_multiple=0)


# --- the command line --------------------------------------------------------------

def test_cli_train_baseline_writes_a_loadable_folder_outside_the_repository(tiny_cache, tmp_path, monkeypatch,
                                                                             capsys):
    from core.checkpoint import shipped

    monkeypatch.setenv("DIFFPHASE_CACHE", str(tmp_path / "cache"))
    args = ["train", "baseline", "--config", "tiny", "--set", "train.steps=4", "--set", "val_every=2",
            "--set", "model.text_encoder=test-bow", "--set", "text_dim=16", "--dataset", tiny_cache]
    assert cli_main(args) == 0
    run = tmp_path / "cache" / "runs" / "baseline-tiny"
    out = run / "model"
    assert (run / "resume.pt").exists() and not os.path.exists(shipped("baseline"))
    card = (out / "README.md").read_text()
    assert "MDM" in card and "issue 20" in card and "do not ship" in card and "non-commercial" in card
    assert "python -m core train baseline --config tiny" in card and "4 steps of 8" in card
    model = MotionDiffusion.load(str(out))
    assert model.config == dataclasses.replace(TINY)
    assert model.meta["training"]["best"]["step"] in (2, 4) and model.meta["training"]["ema_used"] in (True, False)
    assert model.meta["dataset"]["fps"] == 20.0
    assert BaselineGenerator(model)("a person walks forward", 12, 0).shape == (12, D)
    before = (out / "model.safetensors").read_bytes()
    assert cli_main(args) == 0  # resuming a finished run changes nothing
    assert (out / "model.safetensors").read_bytes() == before
    assert "best val loss" in capsys.readouterr().out
    elsewhere = tmp_path / "elsewhere"
    assert cli_main(args + ["--out", str(elsewhere), "--fresh"]) == 0
    MotionDiffusion.load(str(elsewhere))
    assert cli_main(["train", "baseline", "--config", "huge", "--dataset", tiny_cache]) == 2
    assert "unknown baseline config 'huge'" in capsys.readouterr().err
