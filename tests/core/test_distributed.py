"""Training under torchrun (issue 21): two gloo processes train as one, a stopped run goes on with
another world size, rank 0 alone writes; micro-batches and DataLoader workers change nothing."""

import dataclasses
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch

import ddp_runs
from core.data.dataset import MotionDataset
from core.errors import ConfigError
from core.train import distributed
from core.train.distributed import ComputeConfig, Group

TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROOT = os.path.dirname(TESTS)


def torchrun(args: list[str], nproc: int = 2, env: dict | None = None) -> subprocess.CompletedProcess:
    """``python -m torch.distributed.run --standalone --nproc-per-node N ARGS`` (gloo on this machine's CPUs)."""
    full = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([ROOT, TESTS]), **(env or {})}
    run = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node",
                          str(nproc), *args], cwd=ROOT, env=full, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-6000:]
    return run


def assert_same_run(one, two: dict, rtol=1e-5):
    """``one`` (a finished trainer) and ``two`` (``{"state", "history"}``) trained alike, to float rounding.

    The attention's key bias (the middle third of ``in_proj_bias``) has no true gradient: a
    softmax does not see a constant added to every key of a query.  Its gradient is rounding
    noise, which AdamW scales up to the learning rate, so it differs (by ~1e-5) between any two
    summation orders, one process or two; it is left out of the comparison.
    """
    assert [h["step"] for h in one.history] == [h["step"] for h in two["history"]]
    np.testing.assert_allclose([h["loss"] for h in one.history], [h["loss"] for h in two["history"]], rtol=rtol)
    for k, v in one.model.state_dict().items():
        w = two["state"][k]
        if k.endswith("in_proj_bias"):
            third = len(v) // 3
            v, w = torch.cat([v[:third], v[2 * third:]]), torch.cat([w[:third], w[2 * third:]])
        torch.testing.assert_close(w, v, rtol=1e-4, atol=2e-5, msg=k)


@pytest.fixture(scope="module")
def two_processes(tiny_cache, tmp_path_factory):
    """Every tiny trainer run by two gloo processes (4 steps, validated at 2 and 4)."""
    out = tmp_path_factory.mktemp("two")
    run = torchrun([os.path.join(TESTS, "ddp_runs.py"), "--cache", tiny_cache, "--out", str(out)])
    return str(out), run.stdout


@pytest.mark.parametrize("kind", ddp_runs.KINDS)
def test_two_gloo_processes_end_with_the_weights_of_one(two_processes, tiny_dataset, kind):
    out, stdout = two_processes
    digests = dict(re.findall(rf"DIGEST {kind} (\d+) ([0-9a-f]{{64}})", stdout))
    assert set(digests) == {"0", "1"} and digests["0"] == digests["1"]  # both ranks end with the same model
    one = ddp_runs.train(ddp_runs.make(kind, tiny_dataset))
    assert_same_run(one, torch.load(os.path.join(out, f"{kind}.pt"), weights_only=True))


def test_a_stopped_run_goes_on_with_another_world_size(tiny_cache, tiny_dataset, tmp_path):
    """1 process to step 2, then 2 processes from its resume file to step 4 (in micro-batches, the
    batches built by DataLoader workers: DDP's ``no_sync`` and the workers under torchrun), then 1
    process to 6: the loss curve and the weights of one uninterrupted run."""
    resume = str(tmp_path / "diffusion-resume.pt")
    ddp_runs.train(ddp_runs.make("diffusion", tiny_dataset, steps=6, resume_path=resume), stop_at=2)
    assert torch.load(resume, weights_only=True)["step"] == 2
    torchrun([os.path.join(TESTS, "ddp_runs.py"), "--cache", tiny_cache, "--out", str(tmp_path), "--kinds",
              "diffusion", "--steps", "6", "--stop-at", "4", "--micro-batch-size", "4", "--workers", "2"])
    assert torch.load(resume, weights_only=True)["step"] == 4
    resumed = ddp_runs.train(ddp_runs.make("diffusion", tiny_dataset, steps=6, resume_path=resume))
    straight = ddp_runs.train(ddp_runs.make("diffusion", tiny_dataset, steps=6))
    assert [h["step"] for h in resumed.history] == [2, 4, 6]
    assert_same_run(straight, {"state": resumed.model.state_dict(), "history": resumed.history})


SENTINEL = '''
import atexit, os, sys
if os.environ.get("RANK", "0") != "0":
    root = os.path.realpath(os.environ["SENTINEL_ROOT"])
    wrote = []

    def _paths(event, args):
        if event == "open":
            path, mode, flags = args
            writing = (isinstance(mode, str) and any(c in mode for c in "wax+")) or \\
                (isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT))
            return [path] if writing else []
        if event in ("os.rename", "os.remove", "os.mkdir", "os.rmdir", "os.link", "os.symlink", "os.truncate",
                     "shutil.rmtree", "shutil.copyfile", "shutil.move", "tempfile.mkstemp", "tempfile.mkdtemp"):
            return list(args[:2])
        return []

    def _hook(event, args):
        for p in _paths(event, args):
            if isinstance(p, (str, bytes, os.PathLike)) and os.path.realpath(os.fsdecode(p)).startswith(root):
                wrote.append((event, os.fsdecode(p)))

    sys.addaudithook(_hook)
    atexit.register(lambda: print(f"SENTINEL rank {os.environ['RANK']} wrote {wrote!r}", file=sys.stderr, flush=True))
'''


def test_rank_0_alone_writes_files(tiny_cache, tmp_path):
    """``torchrun -m core train autoencoder``: the checkpoint and the resume file once, from rank 0;
    an audit hook in rank 1 (a ``sitecustomize``) sees it write nothing at all."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(SENTINEL)
    out, work = tmp_path / "out", tmp_path / "work"
    run = torchrun(["-m", "core", "train", "autoencoder", "--config", "tiny", "--dataset", tiny_cache, "--out",
                    str(out), "--work", str(work), "--set", "steps=4", "--set", "val_every=2"],
                   env={"PYTHONPATH": os.pathsep.join([str(hook), ROOT]), "SENTINEL_ROOT": str(tmp_path)})
    assert "SENTINEL rank 1 wrote []" in run.stderr, run.stderr[-3000:]
    assert sorted(os.listdir(out)) == ["README.md", "config.json", "model.safetensors"]
    assert sorted(os.listdir(work)) == ["resume.pt"]
    assert sorted(os.listdir(tmp_path)) == ["hook", "out", "work"]
    assert run.stdout.count("autoencoder: ") == 1  # one report, rank 0's
    import json

    with open(out / "config.json") as fh:
        training = json.load(fh)["training"]
    assert training["compute"]["processes"] == 2 and training["compute"]["device"] == "cpu"
    with open(out / "README.md") as fh:
        assert "on 2 processes, cpu, fp32" in fh.read()


@pytest.mark.parametrize("kind,compute", [
    ("autoencoder", ComputeConfig(micro_batch_size=2)),
    ("diffusion", ComputeConfig(micro_batch_size=4, workers=2)),
    ("evaluator", ComputeConfig(micro_batch_size=16, workers=2)),  # the whole share: no micro-batches
    ("baseline", ComputeConfig(micro_batch_size=2)),
    ("travel", ComputeConfig(micro_batch_size=4, workers=2)),
])
def test_micro_batches_and_workers_train_as_the_whole_batch(tiny_dataset, kind, compute):
    whole = ddp_runs.train(ddp_runs.make(kind, tiny_dataset))
    parts = ddp_runs.train(ddp_runs.make(kind, tiny_dataset, compute=compute))
    assert_same_run(whole, {"state": parts.model.state_dict(), "history": parts.history})


def test_workers_build_the_batches_the_training_process_draws(tiny_dataset):
    """The draws stay in the training process: 2 workers give the batches (and generator states) of none."""
    def first(compute, n=4):
        training = ddp_runs.make("diffusion", tiny_dataset, compute=compute)
        torch.manual_seed(7)
        batches = training._batches(np.random.default_rng(7))
        out = [next(batches) for _ in range(n)]
        batches.close()
        return out, torch.get_rng_state()

    inline, inline_after = first(ComputeConfig())
    pooled, pooled_after = first(ComputeConfig(workers=2))
    for (a, sa), (b, sb) in zip(inline, pooled):
        assert sa[0] == sb[0] and torch.equal(sa[1], sb[1])
        for k, v in a.items():
            if isinstance(v, torch.Tensor):
                assert torch.equal(v, b[k]), k
            elif k == "decoded":
                assert all(torch.equal(x, b[k][j]) for j, x in v.items())
            else:
                np.testing.assert_array_equal(v, b[k])
    assert not torch.equal(inline_after, pooled_after)  # the workers' loader drew ahead (the loop restores)


def test_the_plain_one_process_run_is_the_one_before_issue_21(tiny_dataset):
    """Loss histories of the tiny autoencoder and diffusion (dropout on) in one process without a
    launcher: the numbers printed by the code before issue 21 (commit 47cc89e) on the same cache,
    so the random stream, the batches and the loss are those of before.

    The tolerance (1e-3) is that of the sums' order: on two threads without ``-n`` torch's
    reductions split differently and step 2 comes out 1e-4 from the one-thread figure, while
    another batch or random draw moves a step's loss by percents."""
    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.autoencoder import PhaseAutoencoder
    from core.denoiser import CONFIGS
    from core.train.autoencoder import TRAIN_CONFIGS as AE_TRAIN
    from core.train.autoencoder import AutoencoderTraining
    from core.train.diffusion import TRAIN_CONFIGS, DiffusionTraining

    ae = AutoencoderTraining(tiny_dataset, AE_CONFIGS["tiny"], AE_TRAIN["tiny"])
    list(ae.run())
    np.testing.assert_allclose([h["loss"] for h in ae.history], [2.8382919788360597, 2.7777339220046997,
                                                                 2.687576699256897], rtol=1e-3)
    torch.manual_seed(0)
    frozen = PhaseAutoencoder(AE_CONFIGS["tiny"], tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std,
                              tiny_dataset.skeleton).eval()
    model = dataclasses.replace(CONFIGS["tiny"], text_encoder="test-bow", text_dim=16)
    diff = DiffusionTraining(tiny_dataset, model, TRAIN_CONFIGS["tiny"], autoencoder=frozen)
    list(diff.run())
    np.testing.assert_allclose([h["loss"] for h in diff.history], [9.49977171421051, 7.301617574691773,
                                                                   7.861770343780518], rtol=1e-3)
    assert diff.summary().get("compute") is None  # and the checkpoint records what it always did


def test_layouts_that_cannot_train_are_refused(tiny_dataset):
    training = ddp_runs.make("autoencoder", tiny_dataset)  # batch 8
    with pytest.raises(ConfigError, match="batch_size 8 does not split evenly over 3 processes"):
        training._check(Group(world=3, launched=True))
    training.compute = ComputeConfig(micro_batch_size=3)
    with pytest.raises(ConfigError, match="takes 4 samples .* micro-batches of 3"):
        training._check(Group(world=2, launched=True))
    evaluator = ddp_runs.make("evaluator", tiny_dataset, compute=ComputeConfig(micro_batch_size=4))
    with pytest.raises(ConfigError, match="contrastive loss"):
        evaluator._check(Group(world=2, launched=True))
    with pytest.raises(ConfigError, match="bf16 needs a GPU"):
        distributed.uses_bf16(ComputeConfig(precision="bf16"), torch.device("cpu"))
    assert not distributed.uses_bf16(ComputeConfig(), torch.device("cpu"))  # auto: fp32 on the CPU
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="sees no CUDA GPU"):
            distributed.resolve_device(ComputeConfig(device="cuda"))
    assert distributed.resolve_device(ComputeConfig(device="auto")).type == ("cuda" if torch.cuda.is_available()
                                                                             else "cpu")
    for bad in ({"device": "tpu"}, {"precision": "fp16"}, {"micro_batch_size": -1}, {"workers": 1.5}):
        with pytest.raises(ConfigError):
            ComputeConfig(**bad)


def test_shards_cover_the_batch_once_in_micro_batches():
    parts = distributed.shards(16, 2, 4)
    assert [[p.tolist() for p in rank] for rank in parts] == [[[0, 2, 4, 6], [8, 10, 12, 14]],
                                                             [[1, 3, 5, 7], [9, 11, 13, 15]]]
    uneven = distributed.shards(20, 3)
    assert sorted(np.concatenate([p for rank in uneven for p in rank]).tolist()) == list(range(20))


@pytest.mark.parametrize("config", ["tiny", "paper"])
def test_a_training_step_keeps_every_tensor_on_the_models_device(tiny_dataset, config):
    """The autoencoder's and the diffusion's step (a part of a batch, forward and backward) on the
    ``meta`` device: a tensor made on the CPU inside would meet the model's and fail, as on a GPU."""
    from core.autoencoder import CONFIGS as AE_CONFIGS
    from core.autoencoder import PhaseAutoencoder
    from core.denoiser import CONFIGS
    from core.train.autoencoder import TRAIN_CONFIGS as AE_TRAIN
    from core.train.autoencoder import AutoencoderTraining
    from core.train.diffusion import TRAIN_CONFIGS, DiffusionTraining

    meta = torch.device("meta")
    ae_cfg = dataclasses.replace(AE_TRAIN[config], trajectory_weight=1.0, foot_slide_weight=1.0,
                                 foot_height_weight=1.0)
    training = AutoencoderTraining(tiny_dataset, AE_CONFIGS[config], ae_cfg)
    batch = distributed.to_device(training.build(training.draw(np.random.default_rng(0))), meta)
    training.model.to(meta)
    training.part_loss(batch, np.arange(0, ae_cfg.batch_size, 2)).backward()

    torch.manual_seed(0)
    frozen = PhaseAutoencoder(AE_CONFIGS[config], tiny_dataset.normalizer.mean, tiny_dataset.normalizer.std,
                              tiny_dataset.skeleton).eval()
    model = dataclasses.replace(CONFIGS[config], text_encoder="test-bow", text_dim=16,
                                num_phases=frozen.config.num_phases)
    training = DiffusionTraining(tiny_dataset, model, TRAIN_CONFIGS[config], autoencoder=frozen)
    batch = distributed.to_device(training.build(training.draw(np.random.default_rng(0))), meta)
    training.model.to(meta)
    training.on_device(meta)
    loss = training.part_loss(batch, np.arange(0, TRAIN_CONFIGS[config].batch_size, 2))
    loss.backward()
    assert loss.device == meta


def test_a_cache_shared_by_processes_is_read_not_copied(tiny_cache):
    """Clips are views of the memory-mapped feature file (mirror images too, made per window read),
    so processes on one machine share the cache's pages instead of holding a copy each."""
    dataset = MotionDataset(tiny_cache)
    clips = dataset.clips("train", mirror=True)
    own = [c for c in clips if not c.mirrored]
    assert all(np.shares_memory(c.features, dataset.features) for c in own)
    mirrored = [c for c in clips if c.mirrored]
    assert mirrored and all(np.shares_memory(c.features.base, dataset.features) for c in mirrored)
    from core.features import mirror_features

    for c, m in zip(own, mirrored):
        want = mirror_features(np.asarray(c.features), dataset.skeleton)
        np.testing.assert_array_equal(np.asarray(m.features), want)
        np.testing.assert_array_equal(m.features[3:17], want[3:17])
        assert len(m.features) == len(want) and m.features.shape == want.shape



@pytest.mark.parametrize("kind", ddp_runs.KINDS)
def test_bf16_autocast_steps_keep_the_losses_in_float32(tiny_dataset, kind):
    """The GPU's bf16 path (here under the CPU's autocast): the networks run in bfloat16, the loss
    comes back in float32 close to the fp32 one, and the backward pass runs."""
    training = ddp_runs.make(kind, tiny_dataset)
    training.model.train()
    batch = training.build(training.draw(np.random.default_rng(0)))
    fp32 = training.part_loss(batch).item()
    training.bf16 = True
    loss = training.part_loss(batch)
    loss.backward()
    assert loss.dtype == torch.float32 and abs(loss.item() - fp32) < 0.02 * abs(fp32)
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in training.model.parameters())
