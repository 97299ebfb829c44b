"""The phase diffusion: latent form, schedules, the process (samplers, guidance, loss), training, checkpoint."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from core.autoencoder import CONFIGS as AE_CONFIGS
from core.autoencoder import PhaseAutoencoder
from core.denoiser import CONFIGS, DiffusionConfig, PhaseDenoiser, check_compatible
from core.diffusion import DiffusionProcess
from core.errors import CheckpointError, ConfigError
from core.phase import frame_times, frequency_set, latent_from_phases, periodic_signal, phases_from_latent
from core.schedule import NoiseSchedule
from core.train.diffusion import TRAIN_CONFIGS, DiffusionTraining, label_loss, latent_statistics

TINY = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16)


@pytest.fixture(scope="module")
def tiny_ae(tiny_dataset):
    torch.manual_seed(0)
    ae = PhaseAutoencoder(AE_CONFIGS["tiny"], tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std,
                          tiny_dataset.skeleton)
    return ae.eval()


def tiny_model(**kw):
    torch.manual_seed(0)
    return PhaseDenoiser(dataclasses.replace(TINY, **kw)).eval()


def conditions(B, cfg=TINY, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(B, cfg.text_dim, generator=g), torch.randn(B, cfg.feature_dim, generator=g),
            torch.rand(B, generator=g) + 0.5)


def sample(model, text, cycle, pose=None, scale=1.0, steps=None, sampler="ddim", seed=0, noise=None,
           pose_weight=1.0, progress=None):
    """Unstandardised latents ``(B, 3, M)`` sampled from ``model`` by its process."""
    process = DiffusionProcess.from_config(model.config)
    g = torch.Generator().manual_seed(seed)
    if noise is None:
        noise = torch.randn(text.shape[0], 3, model.config.num_phases, generator=g)
    z = process.sample(model.sampling_net, noise, text, cycle, pose, scale, steps or model.config.sample_steps,
                       sampler, g, pose_weight, progress)
    return model.unstandardize(z)


def test_latent_round_trip_and_signal_match_eq2():
    g = torch.Generator().manual_seed(1)
    X = {"a": torch.rand(3, 8, generator=g) + 0.1, "p": torch.rand(3, 8, generator=g),
         "o": torch.randn(3, 8, generator=g)}
    back = phases_from_latent(latent_from_phases(X))
    torch.testing.assert_close(back["a"], X["a"])
    torch.testing.assert_close(back["o"], X["o"])
    dp = (back["p"] - X["p"]) % 1.0  # the same angle: p is defined modulo 1
    assert torch.all((dp < 1e-5) | (dp > 1 - 1e-5))
    # Eq. 2 as written, a sin(2π(f k + p)) + o and a cos(...) + o, computed here in float64.
    F = frequency_set(6, 8)
    k = torch.linspace(0, 2.5, 37, dtype=torch.float64)[None].expand(3, -1)
    angle = 2 * math.pi * (F.double()[None, :, None] * k[:, None, :] + X["p"].double()[:, :, None])
    a, o = X["a"].double()[:, :, None], X["o"].double()[:, :, None]
    want = torch.cat([a * torch.sin(angle) + o, a * torch.cos(angle) + o], 1).float()
    z = latent_from_phases(X)
    torch.testing.assert_close(periodic_signal(z, F, k, cos=True), want, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(periodic_signal(z, F, k, cos=False), want[:, :8], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("name", ["cosine", "linear"])
def test_schedule_invariants(name):
    s = NoiseSchedule(name, 1000)
    ab = s.alpha_bar
    assert ab.shape == (1000,) and torch.all(ab[1:] < ab[:-1]) and torch.all((ab > 0) & (ab < 1))
    assert ab[0] > 0.999 and ab[-1] < 0.01
    ts = s.timesteps(50)
    assert len(ts) == 50 and ts[0] == 999 and ts[-1] == 0 and ts == sorted(ts, reverse=True)
    assert s.timesteps(5000) == list(range(999, -1, -1))
    with pytest.raises(ConfigError):
        s.timesteps(0)
    with pytest.raises(ConfigError, match="unknown noise schedule"):
        NoiseSchedule("quadratic", 10)
    # q(X^n | X^0): mean sqrt(ab) x0 and variance 1 - ab.
    x0 = torch.full((20000, 1), 2.0)
    n = torch.full((20000,), 300)
    xn = s.q_sample(x0, n, torch.randn(20000, 1, generator=torch.Generator().manual_seed(0)))
    assert abs(float(xn.mean()) - 2 * math.sqrt(ab[300])) < 0.03
    assert abs(float(xn.var()) - (1 - ab[300])) < 0.03


def test_ddim_step_with_the_true_x0_lands_on_the_same_noise_path():
    s = NoiseSchedule("cosine", 100)
    g = torch.Generator().manual_seed(0)
    x0, eps = torch.randn(4, 3, 8, generator=g), torch.randn(4, 3, 8, generator=g)
    xn = s.q_sample(x0, torch.full((4,), 70), eps)
    stepped = s.step(xn, x0, 70, 40, eta=0.0, generator=None)
    torch.testing.assert_close(stepped, s.q_sample(x0, torch.full((4,), 40), eps), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(s.step(xn, x0, 70, -1, 0.0, None), x0)
    # DDPM (eta 1, one step) adds the posterior variance beta~ = (1 - ab_prev) / (1 - ab) * beta.
    draws = torch.stack([s.step(xn, x0, 70, 69, 1.0, torch.Generator().manual_seed(i)) for i in range(400)])
    ab, ab_p = float(s.alpha_bar[70]), float(s.alpha_bar[69])
    beta_tilde = (1 - ab_p) / (1 - ab) * (1 - ab / ab_p)
    assert abs(float(draws.var(0).mean()) - beta_tilde) < 0.2 * beta_tilde


class OnPathNet(torch.nn.Module):
    """A dummy denoiser that reads its input: it predicts the ``X̂^0`` whose implied noise is ``eps``,
    ``(zn - √(1 - ᾱ_n) eps) / √ᾱ_n`` (and ``-X̂^0`` without text).  Started on the noise path of
    ``x0`` and ``eps``, a correct DDIM loop stays on it and ends at ``x0`` exactly; a step that
    feeds the wrong ``X^n`` or step index to the network, or combines the estimates wrongly, does not."""

    def __init__(self, schedule, eps, config):
        super().__init__()
        self.schedule, self.eps, self.config = schedule, eps, config
        self.seen = []

    def forward(self, zn, n, text, text_mask, pose, pose_mask, cycle):
        self.seen.append(int(n[0]))
        ab = self.schedule.alpha_bar[n.long()].float()[:, None, None]
        eps = self.eps.repeat(zn.shape[0] // self.eps.shape[0], 1, 1)  # every guidance branch in one batch
        x0 = (zn - (1 - ab).sqrt() * eps) / ab.sqrt()
        return x0 * torch.where(text_mask, 1.0, -1.0)[:, None, None]


def test_ddim_loop_with_a_denoiser_that_reads_its_input_lands_on_x0():
    process = DiffusionProcess(NoiseSchedule("cosine", 50))
    g = torch.Generator().manual_seed(3)
    x0, eps = torch.randn(2, 3, 8, generator=g), torch.randn(2, 3, 8, generator=g)
    net = OnPathNet(process.schedule, eps, TINY)
    steps = process.schedule.timesteps(7)
    start = process.q_sample(x0, torch.full((2,), steps[0]), eps)
    text, pose, cycle = conditions(2)
    trace = list(process.sample_progressive(net, start, text, cycle, None, 1.0, 7))
    assert [(s.done, s.total) for s in trace] == [(i, 7) for i in range(1, 8)]
    assert net.seen == steps  # every step asked at its own index, from N - 1 down
    for s, prev in zip(trace[:-1], steps[1:]):  # each intermediate X^prev is on the path
        torch.testing.assert_close(s.z, process.q_sample(x0, torch.full((2,), prev), eps), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(trace[-1].z, x0, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(process.sample(net, start, text, cycle, None, 1.0, 7), trace[-1].z, atol=0, rtol=0)
    # Guidance s: T(j, ∅) + s (T(j, c) - T(j, ∅)) = -x0 + s (2 x0) = (2s - 1) x0 (one step, from index 0).
    assert process.schedule.timesteps(1) == [0]
    start = process.q_sample(x0, torch.zeros(2, dtype=torch.long), eps)
    guided = process.sample(net, start, text, cycle, None, 2.5, 1)
    torch.testing.assert_close(guided, 4.0 * x0, atol=1e-4, rtol=1e-4)


def test_same_seed_same_latent_and_real_denoiser_shapes():
    model = tiny_model()
    text, pose, cycle = conditions(3)
    runs = [sample(model, text, cycle, pose=pose, sampler=s, steps=4, seed=7)
            for s in ("ddim", "ddim", "ddpm", "ddpm")]
    assert runs[0].shape == (3, 3, TINY.num_phases)
    torch.testing.assert_close(runs[0], runs[1], atol=0, rtol=0)
    torch.testing.assert_close(runs[2], runs[3], atol=0, rtol=0)
    assert not torch.allclose(runs[0], runs[2])  # DDPM adds fresh noise on the way
    other = sample(model, text, cycle, pose=pose, steps=4, seed=8)
    assert not torch.allclose(other, runs[0])
    calls = []
    sample(model, text, cycle, steps=4, progress=lambda i, n: calls.append((i, n)))
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    with pytest.raises(ConfigError, match="sampler"):
        sample(model, text, cycle, sampler="euler")


def denoiser_inputs():
    """The tiny model's process, its denoiser and one batch of two: ``process, net, zn, n, text, pose, on, cycle``."""
    model = tiny_model()
    text, pose, cycle = conditions(2)
    zn, n, on = torch.randn(2, 3, TINY.num_phases), torch.tensor([5, 30]), torch.ones(2, dtype=torch.bool)
    return DiffusionProcess.from_config(model.config), model.denoiser, zn, n, text, pose, on, cycle


def test_guidance_scale_one_is_the_conditional_prediction():
    process, net, zn, n, text, pose, on, cycle = denoiser_inputs()
    cond = net(zn, n, text, on, pose, on, cycle)
    torch.testing.assert_close(process.guided(net, zn, n, text, pose, on, cycle, 1.0), cond)
    uncond = net(zn, n, text, ~on, pose, on, cycle)
    torch.testing.assert_close(process.guided(net, zn, n, text, pose, on, cycle, 3.0), uncond + 3.0 * (cond - uncond),
                               atol=1e-5, rtol=1e-5)
    # A dropped condition ignores its input.
    other_text = torch.randn_like(text)
    torch.testing.assert_close(net(zn, n, text, ~on, pose, on, cycle), net(zn, n, other_text, ~on, pose, on, cycle))
    torch.testing.assert_close(net(zn, n, text, on, pose, ~on, cycle), net(zn, n, text, on, pose * 3, ~on, cycle))


def test_pose_weight_mixes_the_pose_free_prediction_into_every_branch():
    process, net, zn, n, text, pose, on, cycle = denoiser_inputs()
    c_p, c_0 = net(zn, n, text, on, pose, on, cycle), net(zn, n, text, on, pose, ~on, cycle)
    u_p, u_0 = net(zn, n, text, ~on, pose, on, cycle), net(zn, n, text, ~on, pose, ~on, cycle)
    close = dict(atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(process.guided(net, zn, n, text, pose, on, cycle, 1.0, 0.0), c_0, **close)
    torch.testing.assert_close(process.guided(net, zn, n, text, pose, on, cycle, 1.0, 0.25), 0.25 * c_p + 0.75 * c_0,
                               **close)
    cond, uncond = 0.5 * c_p + 0.5 * c_0, 0.5 * u_p + 0.5 * u_0
    torch.testing.assert_close(process.guided(net, zn, n, text, pose, on, cycle, 2.0, 0.5),
                               uncond + 2.0 * (cond - uncond), **close)
    # Weight 1, or no pose to weigh, is the plain guided prediction.
    torch.testing.assert_close(process.guided(net, zn, n, text, pose, ~on, cycle, 2.0, 0.5),
                               process.guided(net, zn, n, text, pose, ~on, cycle, 2.0), **close)
    noise = torch.randn(2, 3, TINY.num_phases)
    denoiser = tiny_model()
    a = sample(denoiser, text, cycle, pose=pose, scale=2.0, steps=3, noise=noise, pose_weight=0.0)
    b = sample(denoiser, text, cycle, scale=2.0, steps=3, noise=noise)
    torch.testing.assert_close(a, b, **close)
    with pytest.raises(ConfigError, match="pose_weight"):
        sample(denoiser, text, cycle, pose=pose, steps=3, pose_weight=1.5)


def test_config_checks():
    with pytest.raises(ConfigError, match="divide num_phases"):
        dataclasses.replace(TINY, phases_per_token=3)
    with pytest.raises(ConfigError, match="schedule"):
        dataclasses.replace(TINY, schedule="sigmoid")
    with pytest.raises(ConfigError, match="guidance"):
        dataclasses.replace(TINY, guidance=float("nan"))


def test_latent_statistics_floor_unused_phases():
    z = torch.randn(100, 3, 8)
    z[:, :, 0] = 0.5  # a phase the encoder never uses
    mean, std = latent_statistics(z)
    assert torch.all(std[:, 0] > 0) and torch.all(std[:, 0] < 0.05)
    torch.testing.assert_close(mean[:, 0], torch.full((3,), 0.5))


def test_training_overfits(tiny_dataset, tiny_ae):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=80, lr=3e-3, ema_decay=0.0, val_every=80)
    training = DiffusionTraining(tiny_dataset, TINY, cfg, autoencoder=tiny_ae)
    assert training.mcfg.feature_dim == 257 and training.train_table.latent.shape[1:] == (3, 8)
    # Each train clip offers its top-W segments, each with the pose at its own t_s.
    assert len(training.train_table) > len(training.train_table.clips)
    first = training.val_table
    torch.testing.assert_close(first.pose[0], tiny_ae.normalize(torch.from_numpy(
        np.array(first.clips[0].features[first.t_s[0]], np.float32))))
    start = training.validate()
    list(training.run())
    end = training.validate()
    assert end["val_latent"] < 0.7 * start["val_latent"] and end["val_cycle"] < start["val_cycle"]
    assert set(start) >= {"val_loss", "val_latent", "val_motion", "val_travel", "val_cycle"}


def random_denoiser(config: DiffusionConfig, seed: int = 0) -> PhaseDenoiser:
    """A denoiser of ``config`` with random weights, latent statistics and cycle head."""
    torch.manual_seed(seed)
    M = config.num_phases
    model = PhaseDenoiser(config, torch.randn(3, M), torch.rand(3, M) + 0.5).eval()
    with torch.no_grad():
        for p in model.parameters():  # the nulls and positions start at zero; make every weight count
            p.add_(0.01 * torch.randn_like(p))
    return model


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_checkpoint_round_trip_of_every_named_config(name, tmp_path):
    config = CONFIGS[name]
    model = random_denoiser(config)
    model.save(str(tmp_path / name), card="# card\n", extra={"autoencoder_sha256": "abc"})
    back = PhaseDenoiser.load(str(tmp_path / name))
    assert back.config == config and back.meta["autoencoder_sha256"] == "abc"
    want, got = model.state_dict(), back.state_dict()
    assert set(got) == set(want) and all(torch.equal(got[k], want[k]) for k in want)
    text, pose, cycle = conditions(2, config)
    zn, n = torch.randn(2, 3, config.num_phases), torch.tensor([3, 17])
    on = torch.ones(2, dtype=torch.bool)
    with torch.no_grad():
        torch.testing.assert_close(back.denoiser(zn, n, text, on, pose, on, cycle),
                                   model.denoiser(zn, n, text, on, pose, on, cycle), atol=0, rtol=0)
    torch.testing.assert_close(back.predict_cycle(text), model.predict_cycle(text), atol=0, rtol=0)
    a = sample(model, text, cycle, pose=pose, scale=2.0, steps=2)
    torch.testing.assert_close(sample(back, text, cycle, pose=pose, scale=2.0, steps=2), a, atol=0, rtol=0)
    with open(tmp_path / name / "config.json") as fh:
        saved = json.load(fh)["config"]
    assert not set(saved) & set(DiffusionConfig.TRAINING_FIELDS)  # training settings stay out


def test_compatibility_with_the_autoencoder(tmp_path, tiny_ae):
    model = tiny_model()
    model.save(str(tmp_path / "diff"), extra={"autoencoder_sha256": "abc"})
    back = PhaseDenoiser.load(str(tmp_path / "diff"))
    tiny_ae.meta = {"weights_sha256": "def"}
    with pytest.raises(CheckpointError, match="another autoencoder"):
        check_compatible(back, tiny_ae)
    tiny_ae.meta = {"weights_sha256": "abc"}
    check_compatible(back, tiny_ae)
    # its decoder refined afterwards on the same encoder: the same latents, so accepted
    tiny_ae.meta = {"weights_sha256": "ghi", "training": {"same_latents_as": ["abc"]}}
    check_compatible(back, tiny_ae)
    tiny_ae.meta = {"weights_sha256": "ghi", "training": {"same_latents_as": ["xyz"]}}
    with pytest.raises(CheckpointError, match="another autoencoder"):
        check_compatible(back, tiny_ae)
    with pytest.raises(CheckpointError, match="predicts 16 phases"):
        check_compatible(tiny_model(num_phases=16), tiny_ae)


def test_old_checkpoints_with_training_fields_still_load(tmp_path):
    model = tiny_model()
    model.save(str(tmp_path / "m"))
    path = tmp_path / "m" / "config.json"
    meta = json.loads(path.read_text())
    meta["config"].update({"text_drop": 0.1, "pose_drop": 0.25, "motion_weight": 1.0, "travel_weight": 1.0})
    path.write_text(json.dumps(meta))
    assert PhaseDenoiser.load(str(tmp_path / "m")).config == model.config
    meta["config"]["sharpness"] = 2.0  # but a field nobody knows is an error
    path.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="sharpness"):
        PhaseDenoiser.load(str(tmp_path / "m"))


def test_shipped_configs_hold_only_architecture_and_inference_defaults():
    from core.autoencoder import AutoencoderConfig
    from core.checkpoint import read_config, shipped

    for kind, cls in (("diffusion", DiffusionConfig), ("autoencoder", AutoencoderConfig)):
        saved = read_config(shipped(kind), kind)["config"]
        assert set(saved) == {f.name for f in dataclasses.fields(cls)}, kind


def test_training_refuses_a_config_that_does_not_fit_the_autoencoder(tiny_dataset, tiny_ae):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=1)
    with pytest.raises(ConfigError, match="feature_dim=100 but the autoencoder it trains on has 257"):
        DiffusionTraining(tiny_dataset, dataclasses.replace(TINY, feature_dim=100), cfg, autoencoder=tiny_ae)
    with pytest.raises(ConfigError, match="num_phases=16 but the autoencoder it trains on has 8"):
        DiffusionTraining(tiny_dataset, dataclasses.replace(TINY, num_phases=16), cfg, autoencoder=tiny_ae)


def test_ema_weights_are_what_is_saved(tmp_path):
    model = PhaseDenoiser(TINY, ema_decay=0.5)
    with torch.no_grad():
        for p in model.denoiser.parameters():
            p.add_(1.0)
    model.update_ema()
    e = next(model.ema.parameters())
    d = next(model.denoiser.parameters())
    torch.testing.assert_close(e, d - 0.5)
    model.save(str(tmp_path / "m"))
    back = PhaseDenoiser.load(str(tmp_path / "m"))
    torch.testing.assert_close(next(back.denoiser.parameters()), e)
    assert back.ema is None


def test_corrupt_checkpoints_are_refused(tmp_path):
    model = tiny_model()
    model.save(str(tmp_path / "m"))
    with pytest.raises(CheckpointError, match="does not exist"):
        PhaseDenoiser.load(str(tmp_path / "missing"))
    (tmp_path / "m" / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(CheckpointError, match="corrupt"):
        PhaseDenoiser.load(str(tmp_path / "m"))
    model.save(str(tmp_path / "ae"))
    with pytest.raises(CheckpointError, match="not 'autoencoder'"):
        PhaseAutoencoder.load(str(tmp_path / "ae"))


def test_cli_train_diffusion_and_resume(tiny_cache, tiny_ae, tmp_path, capsys):
    from core.cli import main as cli_main

    tiny_ae.save(str(tmp_path / "ae"))
    out, work = tmp_path / "diff", tmp_path / "work"
    args = ["train", "diffusion", "--config", "tiny", "--set", "train.steps=4", "--set", "val_every=2",
            "--set", "model.text_encoder=test-bow", "--set", "text_dim=16", "--autoencoder", str(tmp_path / "ae"),
            "--dataset", tiny_cache, "--out", str(out), "--work", str(work)]
    assert cli_main(args) == 0
    card = (out / "README.md").read_text()
    assert "non-commercial" in card and "--config tiny" in card and "train segments" in card
    model = PhaseDenoiser.load(str(out))
    assert model.meta["training"]["best"]["step"] in (2, 4) and model.config.feature_dim == 257
    assert model.meta["training"]["ema_used"] in (True, False)  # the better of EMA and raw weights ships
    ae = PhaseAutoencoder.load(str(tmp_path / "ae"))
    check_compatible(model, ae)  # trained on this one
    before = (out / "model.safetensors").read_bytes()
    assert cli_main(args) == 0  # resuming a finished run changes nothing
    assert (out / "model.safetensors").read_bytes() == before
    assert "best val loss" in capsys.readouterr().out
    missing = args[:args.index("--autoencoder") + 1] + [str(tmp_path / "nope")] + args[args.index("--dataset"):]
    assert cli_main(missing) == 2
    assert "does not exist" in capsys.readouterr().err


def test_cli_runs_chained_by_init_from_keep_the_whole_lineage_in_the_card(tiny_cache, tiny_ae, tmp_path):
    """A run from a run from a run: the card names every ancestor's command, and a run with the decoded
    terms off reports no number for them."""
    from core.cli import main as cli_main

    tiny_ae.save(str(tmp_path / "ae"))
    common = ["--config", "tiny", "--set", "train.steps=2", "--set", "val_every=2", "--set", "model.text_encoder=test-bow",
              "--set", "text_dim=16", "--autoencoder", str(tmp_path / "ae"), "--dataset", tiny_cache]
    for i, more in enumerate(([], ["--set", f"init_from={tmp_path / 'run0'}"],
                              ["--set", f"init_from={tmp_path / 'run1'}", "--set", "motion_weight=0",
                               "--set", "travel_weight=0"])):
        assert cli_main(["train", "diffusion", *common, *more, "--out", str(tmp_path / f"run{i}"),
                         "--work", str(tmp_path / f"work{i}")]) == 0
    meta = PhaseDenoiser.load(str(tmp_path / "run2")).meta["training"]
    assert meta["init_from"]["folder"] == str(tmp_path / "run1")
    assert meta["init_from"]["init_from"]["folder"] == str(tmp_path / "run0")
    card = (tmp_path / "run2" / "README.md").read_text()
    assert card.count("- Started from") == 2 and f"--out {tmp_path / 'run0'}" in card
    selected = next(line for line in card.splitlines() if line.startswith("- Selected on the val split"))
    assert "nan" not in selected and "motion" not in selected and "+ cycle" in selected


def test_set_names_the_config_it_targets():
    from core.cli import split_overrides
    from core.train.diffusion import named_config

    model, train = split_overrides(*named_config("tiny"), ["model.width=64", "train.steps=7", "lr=0.01",
                                                           "travel_weight=0.5"])
    assert (model.width, train.steps, train.lr, train.travel_weight) == (64, 7, 0.01, 0.5)
    assert model == dataclasses.replace(CONFIGS["tiny"], width=64)  # nothing else moved
    with pytest.raises(ConfigError, match="'sharpness' is in neither config"):
        split_overrides(*named_config("tiny"), ["sharpness=2"])
    with pytest.raises(ConfigError, match=r"'model.steps=3': the model config has no field 'steps' \(it is a train"):
        split_overrides(*named_config("tiny"), ["model.steps=3"])  # steps is a training setting
    with pytest.raises(ConfigError, match="takes a int"):
        split_overrides(*named_config("tiny"), ["train.steps=many"])


def test_update_config_rewrites_only_the_config(tmp_path):
    from core.checkpoint import update_config

    model = tiny_model()
    model.save(str(tmp_path / "m"))
    weights = (tmp_path / "m" / "model.safetensors").read_bytes()
    update_config(str(tmp_path / "m"), "diffusion", {"config.guidance": 3.5, "guidance_selection": {"split": "val"}})
    back = PhaseDenoiser.load(str(tmp_path / "m"))
    assert back.config.guidance == 3.5 and back.meta["guidance_selection"] == {"split": "val"}
    assert (tmp_path / "m" / "model.safetensors").read_bytes() == weights
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["config.json", "model.safetensors"]
    with pytest.raises(CheckpointError):
        update_config(str(tmp_path / "nothing"), "diffusion", {"config.guidance": 2.0})
    with pytest.raises(CheckpointError, match="not 'autoencoder'"):
        update_config(str(tmp_path / "m"), "autoencoder", {"config.guidance": 2.0})


def test_decoded_travel_is_one_period_of_the_repeated_motion(tiny_dataset, tiny_ae):
    from core.train.losses import decoded_travel, period_travel

    torch.manual_seed(1)
    z = torch.randn(2, 3, tiny_ae.config.num_phases)
    L = torch.tensor([9, 14])
    got = decoded_travel(tiny_ae, z, L, tiny_dataset.layout)
    for i in range(2):  # the middle period of three, far from the decoder's ends, starts at its own heading
        n = int(L[i])
        feats = tiny_ae.play(tiny_ae.periodic_source(z[i:i + 1], float(n)), frame_times(3 * n), "replicate")
        want = period_travel(feats[:, n:2 * n], torch.tensor([n]), tiny_dataset.layout)[0]
        torch.testing.assert_close(got[i], want, atol=1e-4, rtol=1e-4)


def test_travel_term_targets_the_real_period_and_switches_off(tiny_dataset, tiny_ae):
    training = DiffusionTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=1),
                                 autoencoder=tiny_ae)
    table = training.val_table
    travel = table.travel
    r = 0
    f = table.clips[table.clip[r]].features
    a, b = int(table.t_s[r]), int(table.t_e[r])
    yaw = tiny_dataset.layout.slices["yaw_velocity"]
    np.testing.assert_allclose(float(travel[r, 0]), f[a:b, yaw].sum(), atol=1e-5)
    batch = training._val_batch
    with torch.no_grad():
        parts = training.losses(training.model.denoiser, batch, table, len(table))
    assert float(parts["travel"]) > 0
    training.cfg = dataclasses.replace(training.cfg, travel_weight=0.0)
    assert "travel" not in training.losses(training.model.denoiser, batch, table, len(table))


def test_the_sampler_uses_the_ema_weights(tiny_ae):
    from core.generator import PhaseGenerator

    torch.manual_seed(0)
    model = PhaseDenoiser(TINY, ema_decay=0.5).eval()
    with torch.no_grad():  # the raw weights move on; the EMA copy stays behind
        for p in model.denoiser.parameters():
            p.add_(0.05 * torch.randn_like(p))
    tiny_ae.meta = {}
    gen = PhaseGenerator(model, tiny_ae, steps=3)
    z, cyc = gen.latents(["a person walks forward"], [3])
    text = gen.embed(["a person walks forward"])
    noise = torch.randn(1, 3, TINY.num_phases, generator=torch.Generator().manual_seed(3))
    cycle = torch.as_tensor(cyc, dtype=torch.float32)
    ema = model.unstandardize(gen.process.sample(model.ema, noise, text, cycle, None, gen.guidance, 3))
    raw = model.unstandardize(gen.process.sample(model.denoiser, noise, text, cycle, None, gen.guidance, 3))
    torch.testing.assert_close(z, ema, atol=0, rtol=0)
    assert not torch.allclose(z, raw, atol=1e-4)


@pytest.mark.parametrize("ema_wins", [True, False])
def test_training_ships_the_better_of_ema_and_raw(tiny_dataset, tiny_ae, tmp_path, monkeypatch, ema_wins):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=1, ema_decay=0.5)
    training = DiffusionTraining(tiny_dataset, TINY, cfg, autoencoder=tiny_ae)
    model = training.model
    with torch.no_grad():
        for p in model.denoiser.parameters():
            p.add_(0.05 * torch.randn_like(p))
    ema_before = {k: v.clone() for k, v in model.ema.state_dict().items()}
    raw_before = {k: v.clone() for k, v in model.denoiser.state_dict().items()}
    better, worse = torch.tensor(0.1), torch.tensor(0.2)
    monkeypatch.setattr(training, "losses", lambda net, *a: {
        "loss": (better if (net is model.ema) == ema_wins else worse)})
    training.finish()
    assert training.ema_used is ema_wins
    model.save(str(tmp_path / "m"))
    shipped = PhaseDenoiser.load(str(tmp_path / "m")).denoiser.state_dict()
    want = ema_before if ema_wins else raw_before
    assert all(torch.equal(shipped[k], want[k]) for k in want)


def test_thread_count_changes_results_only_within_the_documented_tolerance(tiny_generator):
    """Summation order differs between 1 and 2 torch threads; the README's determinism note says how much."""
    from core.synthesis import SynthesisOptions, generate

    threads = torch.get_num_threads()
    request = [("a person walks forward", 2.0), ("a person waves", 1.5)]
    try:
        runs = []
        for n in (1, 2):
            torch.set_num_threads(n)
            runs.append(generate(request, SynthesisOptions(fps=30, seed=2), tiny_generator).motion.positions())
    finally:
        torch.set_num_threads(threads)
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-5, rtol=0)  # 0.01 mm; seen: under 0.006 mm


def test_training_goes_on_from_a_checkpoint_and_its_card_says_so(tiny_dataset, tiny_ae, tmp_path):
    from core.train.diffusion import model_card

    base = random_denoiser(TINY, seed=3)
    base.save(str(tmp_path / "base"), card="# base\n\n- Command: `python -m core train diffusion --config tiny`\n")
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=1, init_from=str(tmp_path / "base"))
    training = DiffusionTraining(tiny_dataset, TINY, cfg, autoencoder=tiny_ae)
    model, loaded = training.model, PhaseDenoiser.load(str(tmp_path / "base"))
    for net in (model.denoiser, model.ema):  # both start where the checkpoint stands
        assert all(torch.equal(v, loaded.denoiser.state_dict()[k]) for k, v in net.state_dict().items())
    assert all(torch.equal(v, base.cycle_head.state_dict()[k]) for k, v in model.cycle_head.state_dict().items())
    assert all(torch.equal(v, base.travel_head.net.state_dict()[k]) for k, v in model.travel_head.net.state_dict().items())
    mean, _ = latent_statistics(training.train_table.latent)
    torch.testing.assert_close(model.latent_mean, mean)  # this run's latents, not the checkpoint's
    list(training.run())
    summary = training.summary()
    assert summary["init_from"]["folder"] == str(tmp_path / "base")
    card = model_card(summary, tiny_dataset, "python -m core train diffusion --config tiny", "tiny")
    assert "Started from" in card and "--config tiny`" in card

    with pytest.raises(CheckpointError, match="width"):
        DiffusionTraining(tiny_dataset, dataclasses.replace(TINY, width=TINY.width * 2),
                          dataclasses.replace(cfg, steps=1), autoencoder=tiny_ae)


def test_label_term_lays_the_text_token_out_by_meaning_and_is_not_shipped(tiny_dataset, tiny_ae, tmp_path):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=300, lr=3e-3, ema_decay=0.0, val_every=300,
                              label_weight=1.0, text_noise=0.5)
    training = DiffusionTraining(tiny_dataset, TINY, cfg, autoencoder=tiny_ae)
    head = training.label_head
    assert head is not None and set(head.contents) == {c.content for c in training.train_table.clips}
    content, style = training.train_table.label_content, training.train_table.label_style
    assert int(content.min()) >= 0 and len(content) == len(training.train_table)
    rows = np.arange(len(training.train_table))

    def train_label_loss():
        batch = training._batch(training.train_table, rows, np.random.default_rng(0))
        with torch.no_grad():
            return float(label_loss(head, training.model.denoiser.text_in(batch["text"]), batch["label_content"],
                                    batch["label_style"]))

    start = train_label_loss()
    assert "val_label" in training.validate()
    list(training.run())
    assert train_label_loss() < 0.6 * start
    # the head trains with the model but is not part of the checkpoint
    training.model.save(str(tmp_path / "d"))
    loaded = PhaseDenoiser.load(str(tmp_path / "d"))
    assert not hasattr(loaded, "label_head")
    assert set(loaded.state_dict()) == set(training.model.state_dict()) - {
        k for k in training.model.state_dict() if k.startswith("label_head.")}


def test_text_noise_keeps_embeddings_on_the_sphere_near_their_caption():
    from core.train.diffusion import noisy_text
    g = torch.Generator().manual_seed(0)
    text = torch.nn.functional.normalize(torch.randn(64, 384, generator=g), dim=1)
    moved = noisy_text(text, torch.randn(64, 384, generator=g), 0.5)
    torch.testing.assert_close(moved.norm(dim=1), torch.ones(64))
    cos = (moved * text).sum(1)
    assert 0.85 < float(cos.mean()) < 0.93
    torch.testing.assert_close(noisy_text(text, torch.randn(64, 384, generator=g), 0.0), text)


def test_label_and_noise_settings_must_not_be_negative(tiny_dataset, tiny_ae):
    for field in ("label_weight", "text_noise"):
        with pytest.raises(ConfigError, match="0 or more"):
            DiffusionTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"], **{field: -0.1}),
                              autoencoder=tiny_ae)
