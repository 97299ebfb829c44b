"""The phase autoencoder: shapes, resampling, period exactness through D, overfitting, checkpoint."""

import dataclasses

import numpy as np
import pytest
import torch

from core.autoencoder import CONFIGS, AutoencoderConfig, PhaseAutoencoder, resample_segments
from core.errors import CheckpointError, ConfigError, MotionError
from core.phase import frame_times, latent_from_phases, periodic_signal
from core.train.autoencoder import TRAIN_CONFIGS, AutoencoderTraining, collate
from core.train.losses import period_travel, planted_foot_errors, reconstruction_loss, root_trajectory

TINY = CONFIGS["tiny"]


def tiny_model(config=TINY, skeleton=None):
    torch.manual_seed(0)
    return PhaseAutoencoder(config, np.zeros(257), np.ones(257), skeleton).eval()


def test_resample_segments_by_hand():
    x = torch.arange(20, dtype=torch.float32)[None, :, None].repeat(2, 1, 3)  # value = frame index
    out = resample_segments(x, torch.tensor([2, 0]), torch.tensor([10, 19]), 5)
    torch.testing.assert_close(out[0, :, 0], torch.tensor([2.0, 4.0, 6.0, 8.0, 10.0]))
    torch.testing.assert_close(out[1, :, 0], torch.tensor([0.0, 4.75, 9.5, 14.25, 19.0]))


def test_shapes_and_parameter_ranges():
    m = tiny_model()
    x = torch.randn(3, 30, 257)
    t_s, t_e, T = torch.tensor([0, 5, 10]), torch.tensor([29, 20, 25]), torch.tensor([30, 30, 28])
    X = m.encode(x, t_s, t_e)
    assert set(X) == {"a", "p", "o"} and all(v.shape == (3, TINY.num_phases) for v in X.values())
    assert (X["a"] >= 0).all() and (X["p"] >= -0.5).all() and (X["p"] <= 0.5).all()
    source = m.clip_source(X, t_s, t_e, T)
    assert source(frame_times(30)).shape == (3, 2 * TINY.num_phases, 30)
    assert m.play(source, frame_times(30), "replicate").shape == (3, 30, 257)
    assert m(x, t_s, t_e, T).shape == (3, 30, 257)
    with pytest.raises(MotionError, match="257-D"):
        m.encode(torch.zeros(1, 10, 100), torch.tensor([0]), torch.tensor([9]))


def eq2(X, F, k, cos):
    """Eq. 2 by hand, in float64: ``(B, C, K)`` from ``X`` ``(B, M)``, ``F`` ``(M,)`` or ``(B, M)``, ``k`` ``(K,)``."""
    a, p, o = (X[n].double().numpy()[:, :, None] for n in "apo")
    f = np.broadcast_to(F.double().numpy(), a.shape[:2])[:, :, None]
    angle = 2 * np.pi * (f * k.numpy()[None, None, :] + p)
    parts = [a * np.sin(angle) + o] + ([a * np.cos(angle) + o] if cos else [])
    return np.concatenate(parts, axis=1)


# A clip of 24 frames whose primary segment is frames [2, 20]: k = (t - 2) / 18 there.
_T_S, _T_E, _T = torch.tensor([2, 2]), torch.tensor([20, 20]), torch.tensor([24, 24])
_K = (torch.arange(2, 21, dtype=torch.float64) - 2) / 18


@pytest.mark.parametrize("changes", [{}, {"use_cos": False}, {"max_frequency": 12, "num_phases": 12},
                                     {"max_frequency": 5, "num_phases": 3, "use_cos": False}],
                         ids=["tiny", "sin-only", "F12-M12", "F5-M3-sin-only"])
@torch.no_grad()
def test_fixed_variants_are_eq2_at_the_divisors_of_max_frequency(changes):
    cfg = dataclasses.replace(TINY, **changes)
    m = tiny_model(cfg)
    M = cfg.num_phases
    divisors = [d for d in range(1, cfg.max_frequency + 1) if cfg.max_frequency % d == 0]
    # F: M integer frequencies, ascending, taking every divisor of max_frequency and nothing else.
    F = m.F.tolist()
    assert len(F) == M and F == sorted(F) and set(F) == set(map(float, divisors))
    X = m.encode(torch.randn(2, 24, 257), _T_S, _T_E)
    assert set(X) == {"a", "p", "o"} and all(v.shape == (2, M) for v in X.values())
    C = 2 * M if cfg.use_cos else M
    assert cfg.signal_channels == C and m.decoder.convs[0].in_channels == C
    s = m.clip_source(X, _T_S, _T_E, _T)(frame_times(24))
    assert s.shape == (2, C, 24)
    # Over the segment the signal is Eq. 2 with those frequencies (sin, then cos if use_cos) ...
    np.testing.assert_allclose(s[..., 2:21].double().numpy(), eq2(X, m.F, _K, cfg.use_cos), atol=1e-5)
    # ... so it repeats: the segment's last frame (k = 1) is its first (k = 0), and one period on
    # (phase repetition, k -> k + 1) is the same signal again.
    torch.testing.assert_close(s[..., 20], s[..., 2], atol=1e-5, rtol=0)
    k = torch.linspace(0, 1, 7, dtype=torch.float64)[None].expand(2, -1)
    z = latent_from_phases(X)
    torch.testing.assert_close(periodic_signal(z, m.F, k + 1, cfg.use_cos), periodic_signal(z, m.F, k, cfg.use_cos),
                               atol=1e-5, rtol=0)
    assert m.play(m.clip_source(X, _T_S, _T_E, _T), frame_times(24), "replicate").shape == (2, 24, 257)


@torch.no_grad()
def test_sin_only_is_the_sin_half_of_sin_and_cos():
    both = tiny_model()
    sin_only = tiny_model(dataclasses.replace(TINY, use_cos=False))
    M = TINY.num_phases
    X = both.encode(torch.randn(2, 24, 257), _T_S, _T_E)
    s2 = both.clip_source(X, _T_S, _T_E, _T)(frame_times(24))
    s1 = sin_only.clip_source(X, _T_S, _T_E, _T)(frame_times(24))  # the same X: the lead-in and lead-out too
    assert s1.shape == (2, M, 24) and s2.shape == (2, 2 * M, 24)
    torch.testing.assert_close(s1, s2[:, :M], atol=0, rtol=0)
    assert not torch.allclose(s2[:, M:], s2[:, :M], atol=1e-3)  # the cos half is something else


@torch.no_grad()
def test_deepphase_learns_a_frequency_per_sample_and_does_not_repeat():
    cfg = dataclasses.replace(TINY, phase_model="deepphase")
    m = tiny_model(cfg)
    M = cfg.num_phases
    X = m.encode(torch.randn(2, 24, 257), _T_S, _T_E)
    assert set(X) == {"a", "p", "o", "f"} and all(v.shape == (2, M) for v in X.values())
    assert (X["f"] > 0).all() and not torch.equal(X["f"][0], X["f"][1])  # per sample, from the input
    assert m.encoder.head.out_features == 5 * M
    # Sin only, M channels, whatever use_cos says.
    assert cfg.signal_channels == M and m.decoder.convs[0].in_channels == M
    s = m.clip_source(X, _T_S, _T_E, _T)(frame_times(24))
    assert s.shape == (2, M, 24)
    # Over the segment: Eq. 2's sin with the learned per-sample frequencies, not the fixed set F.
    np.testing.assert_allclose(s[..., 2:21].double().numpy(), eq2(X, X["f"], _K, cos=False), atol=1e-5)
    assert not np.allclose(s[..., 2:21].double().numpy(), eq2(X, m.F, _K, cos=False), atol=1e-3)
    # Generic (non-integer) frequencies: the signal at k = 1 is not the one at k = 0 ...
    f = X["f"].double()
    moving = (f - f.round()).abs() > 0.05  # channels whose frequency is far from an integer
    assert moving.any()
    gap = (s[..., 20] - s[..., 2]).abs()
    assert (gap[moving] > 1e-4).any()
    # ... so phase repetition is refused.
    from core.autoencoder import decode_periods

    with pytest.raises(ConfigError, match="integer frequencies"):
        decode_periods(m, X, 10)
    assert m.play(m.clip_source(X, _T_S, _T_E, _T), frame_times(24), "replicate").shape == (2, 24, 257)


def test_decoding_k_in_1_2_gives_the_motion_of_k_in_0_1():
    m = tiny_model()
    X = m.encode(torch.randn(1, 40, 257), torch.tensor([0]), torch.tensor([39]))
    z = latent_from_phases(X)
    L = 40  # frames per period
    k = torch.arange(3 * L, dtype=torch.float32)[None] / L  # k in [0, 3)
    s = periodic_signal(z, m.F, k)
    torch.testing.assert_close(s[..., L:2 * L], s[..., :L], atol=2e-5, rtol=0)  # the signal: float precision
    source = m.periodic_source(z, float(L))
    with torch.no_grad():
        out = m.play(source, frame_times(3 * L), "replicate")  # (1, 3L, D)
        edge = m.decoder.reach  # frames the end padding can reach
        assert edge == len(m.decoder.convs) * (TINY.kernel_size // 2)
        torch.testing.assert_close(out[:, L + edge:2 * L], out[:, edge:L], atol=1e-4, rtol=0)
        # One period decoded with circular padding is exactly the steady state of the long decode.
        loop = m.play(source, frame_times(L), "circular")
        torch.testing.assert_close(loop, out[:, L:2 * L], atol=1e-4, rtol=0)
        # "continue" decodes amid the signal's own continuation: the middle period of the long decode.
        torch.testing.assert_close(m.play(source, frame_times(L, offset=L), "continue"), out[:, L:2 * L],
                                   atol=1e-5, rtol=0)


def test_continue_gives_a_frame_whatever_window_it_is_decoded_in():
    m = tiny_model()
    z = latent_from_phases(m.encode(torch.randn(2, 30, 257), torch.tensor([0, 3]), torch.tensor([29, 20])))
    source = m.periodic_source(z, torch.tensor([13.0, 17.5]), start=torch.tensor([0.0, 4.0]))
    with torch.no_grad():
        long = m.play(source, frame_times(40, step=0.5, offset=-3.0), "continue")  # (2, 40, D)
        for n in (0, 7, 39):  # the first, a middle and the last frame, each alone
            one = m.play(source, frame_times(1, offset=-3.0 + 0.5 * n), "continue", step=0.5)
            torch.testing.assert_close(one[:, 0], long[:, n], atol=1e-5, rtol=0)
        # Replicate padding does touch the edges: it is a different (clip-like) decode there.
        edge = m.play(source, frame_times(40, step=0.5, offset=-3.0), "replicate")
        assert not torch.allclose(edge[:, 0], long[:, 0], atol=1e-4)
        torch.testing.assert_close(edge[:, 20], long[:, 20], atol=1e-5, rtol=0)
    with pytest.raises(ConfigError, match="edges"):
        m.play(source, frame_times(4), "reflect")


def test_a_few_steps_overfit_a_tiny_batch(tiny_dataset):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=60, batch_size=4, lr=3e-3, val_every=1000)
    training = AutoencoderTraining(tiny_dataset, TINY, cfg)
    training.train_clips = training.train_clips[:4]
    batch = collate([(c.features, *c.segments[0]) for c in training.train_clips])
    x, t_s, t_e, lengths, mask = batch

    def loss_now():
        training.model.eval()
        with torch.no_grad():
            pred = training.model(x, t_s, t_e, lengths)
            return float(reconstruction_loss(training.model, pred, x, mask, tiny_dataset.layout, cfg)["loss"])

    before = loss_now()
    training.cfg = dataclasses.replace(cfg, context=1000)
    list(training.run())
    assert loss_now() < 0.3 * before


#: Every field off its default (asserted below), so that a field the checkpoint drops shows.
OFF_DEFAULT = AutoencoderConfig(num_phases=6, max_frequency=4, use_cos=False, phase_model="deepphase",
                                segment_frames=12, input_channels=3, encoder_width=24, encoder_layers=3,
                                decoder_width=12, decoder_layers=3, kernel_size=3, band_limit=True)


@pytest.mark.parametrize("name", [*sorted(CONFIGS), "off-default"])
def test_checkpoint_round_trip(tmp_path, tiny_dataset, name):
    config = OFF_DEFAULT if name == "off-default" else CONFIGS[name]
    if name == "off-default":
        default = AutoencoderConfig()
        assert all(getattr(config, f.name) != getattr(default, f.name) for f in dataclasses.fields(config))
    norm = tiny_dataset.normalizer
    mean_before = np.array(norm.mean)
    m = PhaseAutoencoder(config, norm.mean, norm.std, tiny_dataset.skeleton)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # every weight and the statistics random: a load that skips or rounds one shows
        for k, t in m.state_dict().items():
            if k != "F":  # F follows from the config (it is not saved)
                r = torch.randn(t.shape, generator=g, dtype=torch.float64).to(t.dtype)
                t.copy_(r.abs() + 0.5 if k == "std" else r)
    m.eval()
    np.testing.assert_array_equal(norm.mean, mean_before)  # the model's buffers are its own copies
    x = torch.from_numpy(np.array(tiny_dataset.clips("train")[0].features[None]))
    args = (x, torch.tensor([2]), torch.tensor([x.shape[1] - 3]), torch.tensor([x.shape[1]]))
    m.save(str(tmp_path / "ae"), card="# card\n")
    back = PhaseAutoencoder.load(str(tmp_path / "ae"))
    assert back.config == config and not back.training and back.feature_dim == m.feature_dim
    sk, sk0 = back.skeleton, tiny_dataset.skeleton
    assert sk.names == sk0.names and tuple(sk.parents) == tuple(sk0.parents)
    np.testing.assert_array_equal(sk.offsets, sk0.offsets)
    np.testing.assert_array_equal(sk.end_sites, sk0.end_sites)
    mine, theirs = m.state_dict(), back.state_dict()
    assert theirs.keys() == mine.keys()
    for k, v in mine.items():
        assert theirs[k].dtype == v.dtype and torch.equal(theirs[k], v), k
    with torch.no_grad():
        torch.testing.assert_close(back(*args), m(*args), atol=0, rtol=0)
    with pytest.raises(CheckpointError, match="'autoencoder' checkpoint, not 'evaluator'|not 'autoencoder'"):
        from core.evaluator import Evaluator
        Evaluator.load(str(tmp_path / "ae"))


def test_cli_train_autoencoder_and_resume(tiny_cache, tmp_path, capsys):
    from core.cli import main as cli_main

    out, work = tmp_path / "ae", tmp_path / "work"
    args = ["train", "autoencoder", "--config", "tiny", "--set", "steps=6", "--set", "val_every=3",
            "--dataset", tiny_cache, "--out", str(out), "--work", str(work)]
    assert cli_main(args) == 0
    card = (out / "README.md").read_text()
    assert "non-commercial" in card and "--config tiny" in card and "Training time" in card
    model = PhaseAutoencoder.load(str(out))
    assert model.config.num_phases == TINY.num_phases and model.meta["training"]["best"]["step"] in (3, 6)
    # Resuming a finished run trains no further and writes the same weights.
    before = (out / "model.safetensors").read_bytes()
    assert cli_main(args) == 0
    assert (out / "model.safetensors").read_bytes() == before
    assert "best val loss" in capsys.readouterr().out
    assert cli_main(["train", "autoencoder", "--config", "huge", "--dataset", tiny_cache]) == 2
    assert "unknown autoencoder config" in capsys.readouterr().err


def test_root_trajectory_matches_feature_decoding(tiny_dataset):
    from core.features import decode

    clip = tiny_dataset.clips("train")[0]
    f = torch.from_numpy(np.array(clip.features[None], np.float32)).double()
    yaw, xz = root_trajectory(f, tiny_dataset.layout)
    m = decode(clip.features, tiny_dataset.skeleton, tiny_dataset.fps)
    np.testing.assert_allclose(xz[0].numpy(), m.root_positions[:, [0, 2]], atol=1e-4)
    # The term is 0 on a perfect reconstruction and counts when switched on.
    model = PhaseAutoencoder(TINY, np.zeros(257), np.ones(257))
    weights = dataclasses.replace(TRAIN_CONFIGS["tiny"], trajectory_weight=1.0)
    x = f.float()
    mask = torch.ones(1, x.shape[1], dtype=torch.bool)
    assert float(reconstruction_loss(model, x, x, mask, tiny_dataset.layout, weights)["trajectory"]) == 0.0
    bent = x.clone()
    bent[..., tiny_dataset.layout.slices["yaw_velocity"]] += 0.01
    assert float(reconstruction_loss(model, bent, x, mask, tiny_dataset.layout, weights)["trajectory"]) > 0.0
    off = reconstruction_loss(model, bent, x, mask, tiny_dataset.layout, TRAIN_CONFIGS["tiny"])
    assert "trajectory" not in off  # the shipped default: off


def test_period_travel_is_where_feature_decoding_ends_up(tiny_dataset):
    from core.features import decode

    clip = tiny_dataset.clips("train")[0]
    f = torch.from_numpy(np.array(clip.features[None], np.float64))
    m = decode(clip.features, tiny_dataset.skeleton, tiny_dataset.fps)
    yaw = tiny_dataset.layout.slices["yaw_velocity"]
    for L in (1, 7, f.shape[1] - 1):
        travel = period_travel(f, torch.tensor([L]), tiny_dataset.layout)[0].numpy()
        # After L frames the root stands where frame L starts, turned by the first L yaw steps.
        np.testing.assert_allclose(travel[1:], m.root_positions[L, [0, 2]], atol=1e-6)
        np.testing.assert_allclose(travel[0], clip.features[:L, yaw].sum(), atol=1e-6)
    # Frames past the length do not count, per row.
    two = period_travel(f.expand(2, -1, -1), torch.tensor([3, 5]), tiny_dataset.layout)
    np.testing.assert_allclose(two[1].numpy(), period_travel(f[:, :5], torch.tensor([5]), tiny_dataset.layout)[0])


def test_decoder_only_training_keeps_the_encoder(tiny_dataset, tmp_path):
    base = AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=4))
    list(base.run())
    base.model.save(str(tmp_path / "base"), card="# x\n\n- Command: `python -m core train autoencoder --x`\n",
                    extra={"training": {"seconds": 60.0}})
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=6, lr=1e-2, init_from=str(tmp_path / "base"),
                              train_parts="decoder", trajectory_weight=1.0)
    tuned = AutoencoderTraining(tiny_dataset, TINY, cfg)
    start = {k: v.clone() for k, v in tuned.model.state_dict().items()}
    for k, v in base.model.state_dict().items():  # it starts from the checkpoint
        torch.testing.assert_close(start[k], v)
    list(tuned.run())
    end = tuned.model.state_dict()
    assert all(torch.equal(end[k], start[k]) for k in start if k.startswith("encoder."))
    assert any(not torch.equal(end[k], start[k]) for k in start if k.startswith("decoder."))
    summary = tuned.summary()
    assert summary["init_from"]["command"] == "python -m core train autoencoder --x"
    from core.train.autoencoder import model_card
    card = model_card(summary, tiny_dataset, "python -m core train autoencoder --y", "tiny")
    assert "Started from" in card and "only the decoder" in card and "--x" in card
    # the refined checkpoint gives its base's latents, so a diffusion trained on the base runs on it
    base_sha = PhaseAutoencoder.load(str(tmp_path / "base")).meta["weights_sha256"]
    assert summary["same_latents_as"] == [base_sha] and "exactly the latents" in card
    whole = AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(cfg, train_parts="all"))
    list(whole.run())
    assert "same_latents_as" not in whole.summary()  # the encoder moved: other latents


def test_a_narrow_decoder_grows_into_a_wider_one_without_changing_its_output(tiny_dataset, tmp_path):
    base = AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=4))
    list(base.run())
    base.model.save(str(tmp_path / "base"), card="# x\n\n- Command: `python -m core train autoencoder --x`\n",
                    extra={"training": {"seconds": 60.0}})
    wide = dataclasses.replace(TINY, decoder_width=TINY.decoder_width * 3)
    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=6, lr=1e-2, init_from=str(tmp_path / "base"),
                              train_parts="decoder")
    run = AutoencoderTraining(tiny_dataset, wide, cfg)
    assert run.model.decoder.convs[1].weight.shape[0] == TINY.decoder_width * 3
    assert run.base["decoder_grown_from"] == TINY.decoder_width
    s = torch.randn(2, TINY.signal_channels, 20)
    # the grown decoder computes what its base did, to rounding ...
    torch.testing.assert_close(run.model.decoder(s), base.model.decoder(s), atol=1e-5, rtol=1e-5)
    list(run.run())
    # ... and its new channels then learn: the output moves and the blocks that started at zero do not stay so
    assert not torch.allclose(run.model.decoder(s), base.model.decoder(s), atol=1e-4)
    last = run.model.decoder.convs[-1].weight
    assert last[:, TINY.decoder_width:].abs().sum() > 0
    summary = run.summary()
    base_sha = PhaseAutoencoder.load(str(tmp_path / "base")).meta["weights_sha256"]
    assert summary["same_latents_as"] == [base_sha]  # the encoder is the base's: its latents
    from core.train.autoencoder import model_card
    card = model_card(summary, tiny_dataset, "python -m core train autoencoder --y", "tiny")
    assert f"{TINY.decoder_width}-wide decoder grown" in card
    # a narrower or otherwise different decoder is not grown into
    for other in (dataclasses.replace(wide, kernel_size=3), dataclasses.replace(wide, decoder_layers=3)):
        with pytest.raises(CheckpointError, match="sizes|match"):
            AutoencoderTraining(tiny_dataset, other, cfg)


def test_bad_starting_points_are_refused(tiny_dataset, tmp_path):
    from core.errors import ConfigError

    with pytest.raises(ConfigError, match="needs init_from"):
        AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"], train_parts="decoder"))
    with pytest.raises(ConfigError, match="train_parts"):
        AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"], train_parts="enc"))
    with pytest.raises(CheckpointError):
        AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"],
                                                                   init_from=str(tmp_path / "nothing")))
    other = PhaseAutoencoder(dataclasses.replace(TINY, decoder_width=TINY.decoder_width * 2),
                             tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std, tiny_dataset.skeleton)
    other.save(str(tmp_path / "wide"))
    with pytest.raises(CheckpointError, match="sizes|match"):
        AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"],
                                                                   init_from=str(tmp_path / "wide")))
    stranger = PhaseAutoencoder(TINY, tiny_dataset.normalizer.mean + 1, tiny_dataset.normalizer.std,
                                tiny_dataset.skeleton)
    stranger.save(str(tmp_path / "stranger"))
    with pytest.raises(CheckpointError, match="other data"):
        AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(TRAIN_CONFIGS["tiny"],
                                                                   init_from=str(tmp_path / "stranger")))
    # Fine-tuning it on this data on purpose: its weights and its own statistics come along.
    run = AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(
        TRAIN_CONFIGS["tiny"], init_from=str(tmp_path / "stranger"), keep_base_stats=True))
    assert torch.equal(run.model.mean, stranger.mean) and run.base["base_stats_kept"]
    assert all(torch.equal(a, b) for a, b in zip(run.model.state_dict().values(), stranger.state_dict().values()))
    # ... or its weights with this data's statistics (a wider corpus the old ones would blow up).
    run = AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(
        TRAIN_CONFIGS["tiny"], init_from=str(tmp_path / "stranger"), new_stats=True))
    assert torch.equal(run.model.mean, torch.tensor(np.asarray(tiny_dataset.normalizer.mean, np.float32)))
    assert run.base["new_stats"] and not run.base["base_stats_kept"]
    weights = {k: v for k, v in stranger.state_dict().items() if k not in ("mean", "std")}
    assert all(torch.equal(run.model.state_dict()[k], v) for k, v in weights.items())
    from core.train.autoencoder import base_lines
    assert "this dataset's feature statistics" in " ".join(base_lines(run.summary()))
    with pytest.raises(ConfigError, match="exclude each other"):
        AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(
            TRAIN_CONFIGS["tiny"], init_from=str(tmp_path / "stranger"), new_stats=True, keep_base_stats=True))


def test_band_limit_leaves_out_only_the_phases_above_the_decoders_nyquist_rate():
    m = tiny_model()  # F = 1, 1, 2, 2, 3, 3, 6, 6
    z = latent_from_phases(m.encode(torch.randn(1, 30, 257), torch.tensor([0]), torch.tensor([29])))
    t = frame_times(16)
    for cycle, kept in ((12.0, 8), (8.0, 6), (5.0, 4), (1.5, 0)):  # f / cycle <= 1/2 is kept
        got = m.periodic_source(z, cycle, band_limit=True)(t)
        keep = (m.F / cycle <= 0.5).float()
        assert int(keep.sum()) == kept
        want_z = torch.cat([z[:, :2] * keep, z[:, 2:]], dim=1)
        torch.testing.assert_close(got, m.periodic_source(want_z, cycle)(t), atol=0, rtol=0)
        if kept == 8:  # nothing above the rate: the band limit changes nothing
            torch.testing.assert_close(got, m.periodic_source(z, cycle)(t), atol=0, rtol=0)
    # What is left out is the offset-free part only: with every phase out, the signal is the offsets.
    flat = m.periodic_source(z, 1.5, band_limit=True)(t)
    torch.testing.assert_close(flat, z[:, 2, :, None].repeat(1, 2, 16), atol=0, rtol=0)


def test_a_band_limited_autoencoder_reconstructs_clips_without_the_phases_above_the_rate():
    """``band_limit`` in the config: the clip's signal (segment and lead-in/out) is that of the
    latents without the phases above the decoder's Nyquist rate at the segment's length."""
    from core.phase import band_limited, clip_signal

    m = tiny_model(dataclasses.replace(TINY, band_limit=True))  # F = 1, 1, 2, 2, 3, 3, 6, 6
    x = torch.randn(2, 30, 257)
    t_s, t_e, lengths = torch.tensor([3, 2]), torch.tensor([8, 27]), torch.tensor([30, 30])  # 5 and 25 frames
    X = m.encode(x, t_s, t_e)
    t = frame_times(30)
    got = m.clip_source(X, t_s, t_e, lengths)(t)
    z = latent_from_phases(X)
    keep = (m.F[None, :] / (t_e - t_s).double()[:, None] <= 0.5).float()  # the 5-frame cycle keeps F <= 2.5
    assert keep[0].tolist() == [1, 1, 1, 1, 0, 0, 0, 0] and keep[1].all()
    want = clip_signal(torch.cat([z[:, :2] * keep[:, None], z[:, 2:]], 1), m.F, t_s, t_e, lengths, t)
    torch.testing.assert_close(got, want, atol=0, rtol=0)
    torch.testing.assert_close(band_limited(z, m.F, (t_e - t_s).double()), torch.cat([z[:, :2] * keep[:, None],
                                                                                   z[:, 2:]], 1))
    plain = tiny_model()  # older checkpoints: every phase
    torch.testing.assert_close(plain.clip_source(X, t_s, t_e, lengths)(t), clip_signal(z, m.F, t_s, t_e, lengths, t))


def test_planted_foot_errors_see_feet_that_slide_or_float_where_the_real_ones_stand(tiny_dataset):
    """The foot terms: 0 on a perfect reconstruction; a root that moves while the labelled feet stand
    slides them (though every root-relative joint is exact); a root that rises floats them; frames
    without contact do not count."""
    layout = tiny_dataset.layout
    clip = tiny_dataset.clips("train")[0]
    x = torch.from_numpy(np.array(clip.features[None], np.float32))
    T = x.shape[1]
    s = layout.slices
    x[..., s["contacts"]] = 0.0
    x[:, : T // 2, s["contacts"]] = 1.0  # every contact joint planted in the first half only
    mask = torch.ones(1, T, dtype=torch.bool)
    model = PhaseAutoencoder(TINY, np.zeros(257), np.ones(257), tiny_dataset.skeleton)
    weights = dataclasses.replace(TRAIN_CONFIGS["tiny"], foot_slide_weight=1.0, foot_height_weight=1.0)
    parts = reconstruction_loss(model, x, x, mask, layout, weights)
    assert float(parts["foot_slide"]) == 0.0 and float(parts["foot_height"]) == 0.0
    slid = x.clone()
    slid[:, :, s["root_velocity"].start] += 0.01  # 1 cm a frame sideways, every frame
    parts = reconstruction_loss(model, slid, x, mask, layout, weights)
    assert float(parts["foot_slide"]) == pytest.approx(1e-4, rel=1e-3) and float(parts["fk"]) == 0.0
    risen = x.clone()
    risen[:, :, s["root_height"]] += 0.02
    parts = reconstruction_loss(model, risen, x, mask, layout, weights)
    assert float(parts["foot_height"]) == pytest.approx(4e-4, rel=1e-3) and float(parts["foot_slide"]) < 1e-10
    late = x.clone()  # wrong only where no foot is planted
    late[:, T // 2 + 1:, s["root_velocity"].start] += 0.01
    late[:, T // 2 + 1:, s["root_height"]] += 0.02
    from core.rotations import sixd_to_matrix
    from core.skeleton import forward_kinematics

    def fk(f):
        rot = sixd_to_matrix(f[..., s["rotations"]].reshape(1, T, layout.num_joints, 6))
        return forward_kinematics(tiny_dataset.skeleton, rot, torch.zeros(1, T, 3))[0]

    slide, height = planted_foot_errors(fk(late), fk(x), late, x, mask, layout)
    assert float(slide) < 1e-10 and float(height) < 1e-10
    off = reconstruction_loss(model, slid, x, mask, layout, TRAIN_CONFIGS["tiny"])
    assert "foot_slide" not in off  # off unless asked for


def test_the_root_height_term_sees_a_flight_the_other_terms_do_not(tiny_dataset):
    """A decoded root that stays down while the real one is in the air (no foot planted: a jump's
    flight) costs nothing in the root-relative and planted-feet terms, and its squared height error
    in the root-height term, on every frame it is wrong."""
    layout = tiny_dataset.layout
    s = layout.slices
    x = torch.from_numpy(np.array(tiny_dataset.clips("train")[0].features[None], np.float32))
    T = x.shape[1]
    x[..., s["contacts"]] = 0.0
    x[:, : T // 2, s["contacts"]] = 1.0
    mask = torch.ones(1, T, dtype=torch.bool)
    model = PhaseAutoencoder(TINY, np.zeros(257), np.ones(257), tiny_dataset.skeleton)
    weights = dataclasses.replace(TRAIN_CONFIGS["tiny"], foot_slide_weight=1.0, foot_height_weight=1.0,
                                  root_height_weight=3.0)
    jump = x.clone()
    jump[:, T // 2 + 1:, s["root_height"]] += 0.4  # the real clip flies 40 cm where no foot is planted
    flat = reconstruction_loss(model, x, jump, mask, layout, weights)
    frames = T - (T // 2 + 1)
    assert float(flat["root_height"]) == pytest.approx(0.16 * frames / T, rel=1e-4)
    assert float(flat["fk"]) == 0.0 and float(flat["foot_height"]) < 1e-10 and float(flat["foot_slide"]) < 1e-10
    exact = reconstruction_loss(model, jump, jump, mask, layout, weights)
    assert float(exact["root_height"]) == 0.0
    assert float(flat["loss"] - exact["loss"]) == pytest.approx(
        float(flat["features"] - exact["features"]) + 3.0 * float(flat["root_height"]), rel=1e-4)
    assert "root_height" not in reconstruction_loss(model, x, jump, mask, layout, TRAIN_CONFIGS["tiny"])


def test_a_checkpoint_carries_its_contact_rule(tmp_path, tiny_dataset):
    from core.checkpoint import update_config
    from core.contacts import ContactRule

    norm = tiny_dataset.normalizer
    m = PhaseAutoencoder(TINY, norm.mean, norm.std, tiny_dataset.skeleton)
    rule = ContactRule((0.14, 0.07, 0.14, 0.07), 0.03, 0.3)
    m.save(str(tmp_path / "ae"), card="# card\n", extra={"contacts": {**rule.to_dict(), "clips": 3}})
    assert PhaseAutoencoder.load(str(tmp_path / "ae")).contact_rule == rule
    m.save(str(tmp_path / "old"), card="# card\n")
    assert PhaseAutoencoder.load(str(tmp_path / "old")).contact_rule is None  # older checkpoints
    for bad in ({"rest": [0.1, 0.1]}, {"rest": "high"}, {"rest": [0.1, 0.1, 0.1, float("nan")]},
                {"rest": [0.1] * 4, "height": -1}):
        update_config(str(tmp_path / "ae"), "autoencoder", {"contacts": bad})
        with pytest.raises(CheckpointError, match="usable autoencoder"):
            PhaseAutoencoder.load(str(tmp_path / "ae"))


def test_the_loss_is_the_weighted_sum_of_every_term_switched_on(tiny_dataset):
    """No term is dropped from the total (a later term once overwrote the trajectory's)."""
    layout = tiny_dataset.layout
    clip = tiny_dataset.clips("train")[0]
    x = torch.from_numpy(np.array(clip.features[None], np.float32))
    x[:, : x.shape[1] // 2, layout.slices["contacts"]] = 1.0  # planted for a while
    pred = x + 0.01 * torch.randn(x.shape, generator=torch.Generator().manual_seed(0))
    mask = torch.ones(1, x.shape[1], dtype=torch.bool)
    model = PhaseAutoencoder(TINY, np.zeros(257), np.ones(257), tiny_dataset.skeleton)
    w = dataclasses.replace(TRAIN_CONFIGS["tiny"], fk_weight=2.0, velocity_weight=3.0, trajectory_weight=5.0,
                            foot_slide_weight=7.0, foot_height_weight=11.0)
    parts = reconstruction_loss(model, pred, x, mask, layout, w)
    want = (parts["features"] + 2.0 * parts["fk"] + 3.0 * parts["velocity"] + 5.0 * parts["trajectory"]
            + 7.0 * parts["foot_slide"] + 11.0 * parts["foot_height"])
    assert all(float(parts[k]) > 0 for k in ("fk", "velocity", "trajectory", "foot_slide", "foot_height"))
    torch.testing.assert_close(parts["loss"], want)


def test_the_leaf_frames_of_its_data_come_with_the_checkpoint(tiny_dataset, tmp_path):
    """The retargeter turns the model's hand and toe frames back for another rig: they are read
    from the checkpoint's data record, and a damaged one is a checkpoint error, not a crash later."""
    from scipy.spatial.transform import Rotation

    from core.skeleton import leaf_joints

    sk = tiny_dataset.skeleton
    leaf = sk.names[leaf_joints(sk)[0]]
    R = Rotation.from_rotvec([0.0, 0.0, 2.9]).as_matrix()
    model = PhaseAutoencoder(TINY, tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std, sk)
    model.save(str(tmp_path / "plain"))
    assert PhaseAutoencoder.load(str(tmp_path / "plain")).leaf_rest is None
    model.save(str(tmp_path / "rolled"), extra={"dataset": {"rig_leaf_rest": {leaf: R.tolist()}}})
    frames = PhaseAutoencoder.load(str(tmp_path / "rolled")).leaf_rest
    np.testing.assert_allclose(frames[sk.names.index(leaf)], R)
    np.testing.assert_allclose(np.delete(frames, sk.names.index(leaf), axis=0), np.broadcast_to(np.eye(3), (sk.num_joints - 1, 3, 3)))
    model.save(str(tmp_path / "damaged"), extra={"dataset": {"rig_leaf_rest": {"Tail": R.tolist()}}})
    with pytest.raises(CheckpointError, match="leaf frame for 'Tail'"):
        PhaseAutoencoder.load(str(tmp_path / "damaged"))


def test_keep_last_ships_the_last_weights_and_says_so(tiny_dataset):
    from core.train.autoencoder import model_card

    cfg = dataclasses.replace(TRAIN_CONFIGS["tiny"], steps=6, val_every=2, lr=1e-2, keep="last")
    runs = {}
    for keep in ("best", "last"):
        runs[keep] = AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(cfg, keep=keep))
        runs[keep].score = lambda record: record["step"]  # a val score that calls the first validation best
        list(runs[keep].run())
    assert runs["best"].best["step"] == 2
    run = runs["last"]
    assert [h["step"] for h in run.history] == [2, 4, 6] and run.best["step"] == 6  # validated, still the last
    final = {k: v.clone() for k, v in run.model.state_dict().items()}
    assert any(not torch.equal(final[k], v) for k, v in runs["best"].model.state_dict().items())
    card = model_card(run.summary(), tiny_dataset, "python -m core train autoencoder --y", "tiny")
    assert "The last weights kept (step 6" in card and "Selected on" not in card
    with pytest.raises(ConfigError, match="keep must be"):
        AutoencoderTraining(tiny_dataset, TINY, dataclasses.replace(cfg, keep="newest"))
