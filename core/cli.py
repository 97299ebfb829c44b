"""Command line of ``core``.

``python -m core data build``          build the dataset cache
``python -m core train evaluator``     train the evaluator (suppl. C)
``python -m core train autoencoder``   train the phase autoencoder (§3.2)
``python -m core train diffusion``     train the phase diffusion (§3.3)
``python -m core train travel``        fit the travel head onto a diffusion checkpoint
``python -m core train baseline``      train the MDM-style motion-space baseline (issue 20; not shipped)
``python -m core eval real``           the "Real" row of Table 1 on the test split
``python -m core generate PROMPT``     make a motion (BVH / npz, preview PNG / GIF)
``python -m core retarget IN.bvh``     put a motion on another BVH skeleton (``--to RIG.bvh --out OUT.bvh``)

Under ``torchrun --nproc-per-node N -m core train KIND ...`` a training runs data-parallel over the N
processes (``--device cuda``: one GPU each); rank 0 alone shows progress and writes the resume file
and the checkpoint (:mod:`core.train.distributed`).

Ctrl-C (SIGINT) and SIGTERM end a command through the same clean-up: temporary files are removed
and the last line says which outputs were written (exit status 128 + the signal's number).  Files
are written as ``<name>.part`` and renamed when complete, so a ``.part`` file is what a killed
(SIGKILL) run leaves.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import shlex
import signal
import sys
import threading

from core.errors import DiffusionPhaseError


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM, raised in the main thread so that ``finally`` clean-up runs.

    Attributes:
        signum: the signal's number; the exit status is ``128 + signum``.
        outcome: what was written, for the user: "nothing was written", "out.bvh was written, ...".
    """

    def __init__(self, signum: int = signal.SIGINT, outcome: str = "nothing was written"):
        super().__init__(outcome)
        self.signum = int(signum)
        self.outcome = outcome

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


#: The signals :func:`interrupt_signals` has received (its handler's raise can be lost: see
#: :func:`check_interrupted`).
_received: list[int] = []


def check_interrupted() -> None:
    """Raise :class:`Interrupted` for a signal received inside :func:`interrupt_signals` whose own
    raise was lost: one that lands while a finalizer (``__del__``) runs is printed as "Exception
    ignored" and the work goes on.  Long loops call this at each step (:func:`_progress`)."""
    if _received:
        raise Interrupted(_received[-1])


@contextlib.contextmanager
def interrupt_signals():
    """Inside, SIGINT and SIGTERM raise :class:`Interrupted` in the main thread; the old handlers return after.

    A signal the process was started to ignore (``nohup``, a background job) stays ignored; outside
    the main thread (where handlers cannot be set) nothing changes.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, _frame):
        _received.append(signum)
        raise Interrupted(signum)

    previous = {}
    outer = list(_received)
    _received.clear()
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            old = signal.getsignal(sig)
            if old is not signal.SIG_IGN:
                previous[sig] = old
                signal.signal(sig, handler)
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, signal.SIG_DFL if old is None else old)
        _received[:] = outer


def _signature(path: str):
    """What identifies the file at ``path`` now (None: there is none); a replaced file gets a new one."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_dev, st.st_mtime_ns, st.st_size


def check_writable(path: str, error: type[Exception] = DiffusionPhaseError) -> None:
    """Refuse, before any work, an output file that cannot be written: a folder, a path below a
    regular file, or a folder where no file can be made (tried, so it holds for root too).

    Raises ``error`` with a one-line message.
    """
    import tempfile

    full = os.path.abspath(path)
    if os.path.isdir(full):
        raise error(f"{path} is a folder; give the name of a file to write")
    existing = os.path.dirname(full)
    while not os.path.exists(existing):  # the folders still to make go below this one
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise error(f"cannot write {path}: {existing} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".diffusionphase-", suffix=".part", dir=existing)
    except OSError as err:
        raise error(f"cannot write {path}: no file can be made in {existing} ({err.strerror})") from None
    os.close(fd)
    os.remove(probe)


def _join(names: list[str]) -> str:
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


class Outputs:
    """The files a command writes, noted before it starts, to say truthfully which an interruption left written.

    ``Outputs(("file", "out.bvh"), ("preview", "x.png"))``; a file counts as written when it is new or
    was replaced since (an old file kept in place was not written).
    """

    def __init__(self, *items: tuple[str, str]):
        self.items = [(kind, path, _signature(path)) for kind, path in items]

    def written(self) -> list[tuple[str, str]]:
        return [(kind, path) for kind, path, sig in self.items if _signature(path) not in (None, sig)]

    @staticmethod
    def _phrase(items: list[tuple[str, str]]) -> tuple[str, bool]:
        groups: dict[str, list[str]] = {}
        for kind, path in items:
            groups.setdefault(kind, []).append(path)
        parts = []
        for kind, paths in groups.items():
            if kind == "file":
                parts += paths
            else:
                parts.append(f"the {kind}{'s' if len(paths) > 1 else ''} {_join(paths)}")
        return _join(parts), len(items) > 1

    def outcome(self) -> str:
        """``"nothing was written"``, ``"out.bvh was written, the preview x.png was not"``, ..."""
        done = self.written()
        if not done:
            return "nothing was written"
        rest = [(kind, path) for kind, path, _ in self.items if (kind, path) not in done]
        text, plural = self._phrase(done)
        text += f" {'were' if plural else 'was'} written"
        if rest:
            other, plural = self._phrase(rest)
            text += f", {other} {'were' if plural else 'was'} not"
        return text


def _progress(iterator, desc: str, unit: str = "clip"):
    """Drive a ``(done, total)`` generator with a tqdm bar (stderr)."""
    from tqdm import tqdm

    bar = None
    try:
        for done, total in iterator:
            check_interrupted()
            if bar is None:
                bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, mininterval=1.0)
            bar.update(done - bar.n)
    finally:
        if bar is not None:
            bar.close()
        close = getattr(iterator, "close", None)
        if close is not None:  # a generator stopped by an exception here runs its clean-up now
            close()


#: The progress bar of every long command (the batch's generation too).
progress = _progress


def _data_build(args: argparse.Namespace) -> int:
    from core.data.build import BuildConfig, DatasetBuild, format_summary

    config = BuildConfig()
    overrides = {}
    for field in dataclasses.fields(BuildConfig):
        value = getattr(args, field.name, None)
        if value is not None:
            overrides[field.name] = value
    config = dataclasses.replace(config, **overrides)
    build = DatasetBuild(args.source, args.out, config, workers=args.workers, strict=args.strict)
    _progress(build.run(), "building dataset")
    print(format_summary(build.summary, build.skipped))
    print(f"cache: {build.out_dir}")
    return 0


def _dataset(path: str | None):
    from core.data.build import default_dataset_dir
    from core.data.dataset import MotionDataset

    return MotionDataset(path or default_dataset_dir())


def split_overrides(model_cfg, train_cfg, assignments: list[str]):
    """Apply ``--set [model.|train.]key=value`` to the config it names.

    ``model.KEY`` targets the model config (what the checkpoint ships: sizes, inference
    defaults), ``train.KEY`` the training config (steps, learning rate, loss weights).  A bare
    ``KEY`` is taken where exactly one of the two has it.
    """
    from core.checkpoint import override
    from core.errors import ConfigError

    configs = {"model": model_cfg, "train": train_cfg}
    fields = {name: {f.name for f in dataclasses.fields(cfg)} for name, cfg in configs.items()}
    routed: dict[str, list[str]] = {"model": [], "train": []}
    for item in assignments:
        key, sep, value = item.partition("=")
        head, dot, field = key.strip().partition(".")
        if dot and head in configs:
            target = head
            if field not in fields[target]:
                other = "train" if target == "model" else "model"
                hint = f" (it is a {other} setting: {other}.{field})" if field in fields[other] else ""
                raise ConfigError(f"bad override {item!r}: the {target} config has no field {field!r}{hint}; "
                                  f"its fields: {', '.join(sorted(fields[target]))}")
        else:
            field = key.strip()
            owners = [name for name in configs if field in fields[name]]
            if len(owners) != 1:
                where = "both configs" if owners else "neither config"
                raise ConfigError(f"bad override {item!r}: {field!r} is in {where}; write model.{field}=... "
                                  f"or train.{field}=... (model: {', '.join(sorted(fields['model']))}; "
                                  f"train: {', '.join(sorted(fields['train']))})")
            target = owners[0]
        routed[target].append(f"{field}{sep}{value}")
    return override(model_cfg, routed["model"]), override(train_cfg, routed["train"])


def _rank() -> int:
    """This process's rank under ``torchrun`` (0 when started alone): only rank 0 writes files and progress."""
    try:
        return int(os.environ.get("RANK", "0"))
    except ValueError:
        return 0


def _compute(args: argparse.Namespace):
    """The :class:`core.train.distributed.ComputeConfig` of ``--device``, ``--precision``, ``--micro-batch-size``
    and ``--workers``."""
    from core.train.distributed import ComputeConfig

    return ComputeConfig(device=args.device, precision=args.precision, micro_batch_size=args.micro_batch_size,
                         workers=args.workers)


def _drive(run, desc: str) -> None:
    """Run a training generator: with a progress bar on rank 0, silently on the others."""
    if _rank() == 0:
        _progress(run, desc, unit="step")
    else:
        for _ in run:
            pass


def _resume_file(args: argparse.Namespace, kind: str) -> str:
    import os

    from core.train.common import default_work_dir

    work = args.work or default_work_dir(f"{kind}-{args.config}")
    resume = os.path.join(work, "resume.pt")
    if args.fresh and os.path.exists(resume) and _rank() == 0:  # rank 0 alone reads it (and hands it on)
        os.remove(resume)
    return resume


def _command(args: argparse.Namespace, kind: str) -> str:
    return f"python -m core train {kind} " + " ".join(shlex.quote(a) for a in args.argv)


def _dataset_meta(dataset) -> dict:
    """The data version a checkpoint records: every source's file name and sha256, format, rate, twist."""
    sources = [{"file": os.path.basename(str(s.get("path"))), "sha256": s.get("sha256")}
               for s in dataset.meta.get("sources") or []]
    return {"source_sha256": dataset.meta.get("source_sha256"), **({"sources": sources} if sources else {}),
            "format_version": dataset.meta.get("format_version"), "fps": dataset.fps,
            "rig_twist_deg": dataset.meta.get("rig_twist_deg"),
            **({"rig_leaf_rest": dataset.meta["rig_leaf_rest"]} if dataset.meta.get("rig_leaf_rest") else {})}


def _run_training(args: argparse.Namespace, kind: str, module, training_cls, summary_keys: tuple[str, ...],
                  evaluate=None, training_kwargs: dict | None = None, extra: dict | None = None,
                  default_out: str | None = None):
    """Train model ``kind`` by its named config, then save the checkpoint with its model card.

    ``training_kwargs`` go to ``training_cls``; ``extra`` entries are added to ``config.json`` (or
    a function of the dataset that makes them).  Without ``--out`` the checkpoint goes to
    ``default_out``, or to the shipped folder ``models/<kind>`` when that is None.

    Under ``torchrun`` every rank trains and rank 0 alone writes and reports; the others return None.
    """
    from core.checkpoint import shipped

    model_cfg, train_cfg = split_overrides(*module.named_config(args.config), args.set)
    dataset = _dataset(args.dataset)
    out = args.out or default_out or shipped(kind)
    training = training_cls(dataset, model_cfg, train_cfg, resume_path=_resume_file(args, kind),
                            compute=_compute(args), **(training_kwargs or {}))
    try:
        _drive(training.run(), f"training {kind} ({args.config})")
    except KeyboardInterrupt as err:
        import os

        resume = training.resume_path
        saved = f"; the run resumes from {resume} (saved at its last validation) when started again with the " \
                "same command" if resume and os.path.exists(resume) else ""
        err.outcome = f"the checkpoint {out} was not written{saved}"
        raise
    if _rank() != 0:
        return None
    summary = training.summary()
    summary_keys = (*summary_keys, "compute")  # where it trained, when not one process on the CPU
    evaluation = evaluate(training.model, dataset) if evaluate is not None else None
    card = module.model_card(summary, dataset, _command(args, kind), args.config, evaluation)
    training.model.save(out, card=card, extra={"training": {k: summary[k] for k in summary_keys if k in summary},
                                               "dataset": _dataset_meta(dataset),
                                               **((extra(dataset) if callable(extra) else extra) or {})})
    print(f"{kind}: {out} (best at step {(summary['best'] or {}).get('step')}, {summary['seconds'] / 60:.1f} min)")
    return summary["best"] or {}


def _train_evaluator(args: argparse.Namespace) -> int:
    from core.train import evaluator as module

    def real_row(model, dataset):
        if len(dataset.clips("test", mirror=True)) < 300:  # too few for the protocol (Diversity's 300 pairs)
            return None
        from core.eval import EvalConfig, Evaluation

        run = Evaluation(model, dataset, EvalConfig(replications=5))
        _progress(run.run(), "Real row (test)", unit="round")
        return run.result

    best = _run_training(args, "evaluator", module, module.EvaluatorTraining,
                         ("best", "seconds", "train_clips", "val_clips", "probe_train_accuracy", "train_config"),
                         real_row)
    if best is not None:
        print(f"best val R-precision {best.get('r_precision')}, val loss {best.get('val_loss')}")
    return 0


def _train_autoencoder(args: argparse.Namespace) -> int:
    from core.train import autoencoder as module

    best = _run_training(args, "autoencoder", module, module.AutoencoderTraining,
                         ("best", "seconds", "train_clips", "val_clips", "init_from", "one_off_contents", "same_latents_as",
                          "train_config"),
                         extra=lambda dataset: {"contacts": module.contact_calibration(dataset)})
    if best is not None:
        print(f"best val loss {best.get('val_loss')} (FK RMSE {best.get('val_fk_rmse_mm')} mm)")
    return 0


def _train_diffusion(args: argparse.Namespace) -> int:
    from core.autoencoder import PhaseAutoencoder
    from core.checkpoint import shipped
    from core.train import diffusion as module

    autoencoder = PhaseAutoencoder.load(args.autoencoder or shipped("autoencoder"))
    best = _run_training(args, "diffusion", module, module.DiffusionTraining,
                         ("best", "seconds", "train_clips", "val_clips", "train_segments", "ema_used", "ema_comparison",
                          "init_from", "one_off_contents", "once_head_fit", "train_config"),
                         training_kwargs={"autoencoder": autoencoder, "text_weights": args.clip_weights},
                         extra={"autoencoder_sha256": autoencoder.meta["weights_sha256"]})
    if best is not None:
        print(f"best val loss {best.get('val_loss')} (latent {best.get('val_latent')}, motion "
              f"{best.get('val_motion')})")
    return 0


def _baseline_out(args: argparse.Namespace) -> str:
    """Where ``train baseline`` writes without ``--out``: ``model`` in the run's work folder
    (``$DIFFPHASE_CACHE/runs/baseline-NAME/model``), outside the repository: the weights do not ship."""
    from core.train.common import default_work_dir

    return os.path.join(args.work or default_work_dir(f"baseline-{args.config}"), "model")


def _train_baseline(args: argparse.Namespace) -> int:
    from core.train import baseline as module

    best = _run_training(args, "baseline", module, module.BaselineTraining,
                         ("best", "seconds", "train_clips", "val_clips", "ema_used", "ema_comparison", "train_config"),
                         training_kwargs={"text_weights": args.clip_weights}, default_out=_baseline_out(args))
    if best is not None:
        print(f"best val loss {best.get('val_loss')} (x0 {best.get('val_x0')})")
    return 0


def _train_travel(args: argparse.Namespace) -> int:
    """Fit the travel head (the turn and travel a prompt means) onto a diffusion checkpoint."""
    import re

    from core.checkpoint import shipped
    from core.denoiser import PhaseDenoiser
    from core.errors import ConfigError
    from core.text import text_encoder
    from core.train import travel as module

    base = args.diffusion or shipped("diffusion")
    diffusion = PhaseDenoiser.load(base)
    train_cfg = module.named_config(args.config)
    model_cfg, train_cfg = split_overrides(diffusion.config, train_cfg, args.set)
    if model_cfg != diffusion.config:
        raise ConfigError("train travel fits only the head: set training fields (steps, lr, batch_size, ...), "
                          "not the diffusion model's")
    dataset = _dataset(args.dataset)
    out = args.out or base
    text = text_encoder(diffusion.config.text_encoder, args.clip_weights)
    training = module.TravelHeadTraining(dataset, diffusion, text, train_cfg, resume_path=_resume_file(args, "travel"),
                                         compute=_compute(args))
    try:
        _drive(training.run(), f"fitting the travel head ({args.config})")
    except KeyboardInterrupt as err:
        err.outcome = f"the checkpoint {out} was not written"
        raise
    if _rank() != 0:
        return 0
    summary = training.summary()
    card_path = os.path.join(base, "README.md")
    card = ""
    if os.path.exists(card_path):
        with open(card_path, encoding="utf-8") as fh:
            card = fh.read()
    card = re.split(r"\n## Travel head \(fitted afterwards\)\n", card)[0].rstrip("\n")
    card += "\n\n" + module.card_section(summary, dataset, _command(args, "travel"), args.config)
    extra = {k: v for k, v in diffusion.meta.items() if k not in ("kind", "format_version", "config", "weights_sha256")}
    extra["travel_head_training"] = {k: summary[k] for k in ("best", "seconds", "train_clips", "val_clips",
                                                             "train_segments", "train_config")}
    extra["travel_head_training"]["dataset"] = _dataset_meta(dataset)
    training.model.save(out, card=card, extra=extra)
    best = summary["best"] or {}
    print(f"travel head: {out} (best at step {best.get('step')}, {summary['seconds'] / 60:.1f} min; val turn error "
          f"{best.get('val_turn_deg_s', float('nan')):.2f} deg/s, speed {best.get('val_speed_m_s', float('nan')):.3f} m/s)")
    return 0


def _eval_real(args: argparse.Namespace) -> int:
    import json
    import os

    from core.checkpoint import shipped
    from core.eval import EvalConfig, Evaluation, format_table, sanity_generators
    from core.evaluator import Evaluator

    evaluator = Evaluator.load(args.evaluator or shipped("evaluator"))
    dataset = _dataset(args.dataset)
    config = EvalConfig(split=args.split, replications=args.replications, seed=args.seed,
                        batch_size=args.batch_size, diversity_times=args.diversity_times)
    rows = []
    real = Evaluation(evaluator, dataset, config)
    _progress(real.run(), "Real", unit="round")
    rows.append(real.result)
    if not args.no_checks:
        check_cfg = dataclasses.replace(config, replications=max(1, min(5, args.replications)), mm_prompts=0)
        for name, gen in sanity_generators(dataset, args.split).items():
            run = Evaluation(evaluator, dataset, check_cfg, gen, name)
            _progress(run.run(), name, unit="motion")
            rows.append(run.result)
    print(format_table(rows))
    from core.eval import format_by_content

    print(format_by_content(rows))
    from core.eval import embedding_figure

    figure = os.path.splitext(args.out)[0] + ".png"
    embedding_figure(evaluator, dataset, figure, args.split, args.seed)
    out = args.out
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    report = {"evaluator": os.path.relpath(args.evaluator or shipped("evaluator")),
              "evaluator_training": evaluator.meta.get("training"),
              "dataset": {"root": dataset.root, "source_sha256": dataset.meta.get("source_sha256")},
              "real": rows[0], "checks": rows[1:]}
    tmp = out + ".part"
    try:
        with open(tmp, "w") as fh:
            json.dump(report, fh, indent=1)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    print(f"results: {out}, {figure}")
    return 0


#: Units a segment's length may carry: ``"walk:6"``, ``"walk:6s"``, ``"walk:1.5 min"``.
_UNITS = {"": 1.0, "s": 1.0, "sec": 1.0, "secs": 1.0, "second": 1.0, "seconds": 1.0,
          "min": 60.0, "mins": 60.0, "minute": 60.0, "minutes": 60.0}


def parse_segment(text: str, default_seconds: float | None = None):
    """``"PROMPT:LENGTH"`` → ``(prompt, seconds)``; the length is seconds (``6``, ``6s``, ``6 sec``) or
    minutes (``1.5min``), and may be left to ``default_seconds``.

    A colon followed by text that is not a length belongs to the prompt ("a person says: hi"); a
    length with a unit we do not know ("walk:6h", "walk:6 frames") is refused, never read as prompt.
    """
    import re

    from core.errors import SynthesisError

    prompt, sep, tail = text.rpartition(":")
    if sep:
        m = re.fullmatch(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|nan|inf)\s*([A-Za-z]*)\s*", tail)
        if m:
            unit = m.group(2).lower()
            if unit not in _UNITS:
                raise SynthesisError(f"{text!r}: the length {tail.strip()!r} has a unit we do not read; give "
                                     "seconds (6, 6s) or minutes (1.5min)")
            return prompt, float(m.group(1)) * _UNITS[unit]
        if re.match(r"\s*[-+]?\.?\d", tail):
            raise SynthesisError(f"{text!r}: {tail.strip()!r} is not a length; a segment is PROMPT:SECONDS, "
                                 "e.g. 'walk forward:6' or 'walk forward:6s'")
    if default_seconds is None:
        raise SynthesisError(f"a segment is PROMPT:SECONDS, e.g. 'walk forward:6', got {text!r}")
    return text, float(default_seconds)


OUTPUT_TYPES = (".bvh", ".npz")
PREVIEW_TYPES = (".png", ".gif")
DEFAULT_SECONDS = 10.0


def add_request_arguments(p: argparse.ArgumentParser, prompt_flag: bool = False) -> None:
    """The arguments of a generation request, shared by ``python -m core generate`` and the batch.

    ``prompt_flag``: the prompt is ``--prompt TEXT`` (the batch) instead of a positional argument.
    """
    if prompt_flag:
        p.add_argument("--prompt", help='generate from a prompt, e.g. "a person walks forward"')
    else:
        p.add_argument("prompt", nargs="?", help='what the character does, e.g. "a person walks forward"')
    p.add_argument("--seconds", type=float, default=None,
                   help=f"length of the prompt (default {DEFAULT_SECONDS:g}), and of --segment items that give none")
    p.add_argument("--segment", action="append", default=[], metavar="PROMPT:SECONDS",
                   help='a segment of a chain, e.g. --segment "walk forward:6" --segment "wave both hands:4"')
    p.add_argument("--mode", choices=["repeat", "generate"], default="repeat",
                   help="repeat one sample's period (default) or sample each period anew")
    p.add_argument("--loop", action="store_true", help="make the motion a seamless loop (one segment)")
    p.add_argument("--cycle", type=float, default=None, help="seconds per period (default: predicted from the text)")
    p.add_argument("--once", action=argparse.BooleanOptionalAction, default=None,
                   help="--once: play each prompt's action once and hold the pose it ends in (a raise of the hand, "
                        "a bow); --no-once: repeat it; default: as the model reads each prompt")
    p.add_argument("--fps", type=float, default=None, help="output frame rate (default 30)")
    p.add_argument("--seed", type=int, default=0, help="0 to 2147483647; the same seed gives the same motion")
    p.add_argument("--nearest-caption", action="store_true",
                   help="read each prompt as the nearest of the captions the model trained on (printed with each "
                        "segment): keeps more of the style of free phrasings, but can drop a direction or an "
                        "order ('running backward' read as 'running forward'); default: as typed")
    p.add_argument("--guidance", type=float, default=None, help="guidance scale (default: the model's)")
    p.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the model's)")
    p.add_argument("--blend", type=float, default=0.5, help="seconds of cross-fade across each join (default 0.5)")
    p.add_argument("--switch-pose-weight", type=float, default=None, metavar="W",
                   help="how strongly a new prompt follows the pose the last one ends in, 0 to 1 "
                        "(default: the synthesizer's, chosen by benchmarks/chained_prompts.py)")
    p.add_argument("--continue-pose-weight", type=float, default=None, metavar="W",
                   help="how strongly each next period of the same prompt (--mode generate) follows the pose "
                        "the last one ends in, 0 to 1 (default: the synthesizer's, chosen by "
                        "benchmarks/continue_pose.py)")
    p.add_argument("--start-bvh", metavar="FILE", help="continue from the last frame of this BVH clip")
    p.add_argument("--no-cleanup", dest="cleanup", action="store_false",
                   help="keep the decoder's motion as it is: no planted feet, floor or drift removal "
                        "(core.cleanup; on by default)")
    p.add_argument("--heading", choices=["prompt", "free"], default="prompt",
                   help="how each period turns: 'prompt' (default), as the prompt means (the model's travel head: "
                        "a straight walk stays straight at any length, a turning one keeps turning), or 'free', "
                        "as decoded")
    p.add_argument("--diffusion", help="diffusion checkpoint folder (default: models/diffusion)")
    p.add_argument("--autoencoder", help="autoencoder checkpoint folder (default: models/autoencoder)")
    p.add_argument("--clip-weights", help="ViT-B/32 weights file, for a model trained with the clip encoder")


def request_from_args(args: argparse.Namespace):
    """``(segments, options)`` of a generation request's arguments (see :func:`add_request_arguments`),
    checked before any model loads."""
    from core.errors import SynthesisError
    from core.synthesis import (CONTINUE_POSE_WEIGHT, SWITCH_POSE_WEIGHT, Segment, SynthesisOptions, check_request,
                                check_start_bvh)

    seconds = DEFAULT_SECONDS if args.seconds is None else args.seconds
    pairs = [(args.prompt, seconds)] if args.prompt is not None else []
    pairs += [parse_segment(t, args.seconds) for t in args.segment]
    if not pairs:
        raise SynthesisError('give a prompt, e.g. python -m core generate "a person walks forward" --seconds 10, '
                             'or --segment "walk forward:6" --segment "wave:4"')
    if args.loop and len(pairs) > 1:
        raise SynthesisError("--loop makes one segment loop; a chain of prompts cannot end where it began")
    segments = [Segment(p, s, args.mode, args.loop, args.cycle, once=getattr(args, "once", None)) for p, s in pairs]
    options = SynthesisOptions(
        fps=30.0 if args.fps is None else args.fps, seed=args.seed, guidance=args.guidance, blend=args.blend,
        switch_pose_weight=SWITCH_POSE_WEIGHT if args.switch_pose_weight is None else args.switch_pose_weight,
        continue_pose_weight=(CONTINUE_POSE_WEIGHT if getattr(args, "continue_pose_weight", None) is None
                              else args.continue_pose_weight),
        start_pose=args.start_bvh, cleanup=args.cleanup, heading=getattr(args, "heading", "prompt"))
    check_request(segments, options.fps)
    if args.start_bvh is not None:
        check_start_bvh(args.start_bvh)
    return segments, options


def generator_from_args(args: argparse.Namespace):
    """The :class:`core.generator.PhaseGenerator` a request's arguments name."""
    from core.generator import PhaseGenerator

    return PhaseGenerator.shipped(args.diffusion, args.autoencoder, steps=args.steps,
                                  text_weights=args.clip_weights, nearest=getattr(args, "nearest_caption", False))


def _generate(args: argparse.Namespace) -> int:
    from core.errors import SynthesisError

    segments, options = request_from_args(args)
    root_path = _path_request(args, segments)
    for path, kinds in [(args.out, OUTPUT_TYPES)] + [(p, PREVIEW_TYPES) for p in args.preview]:
        if os.path.splitext(path)[1].lower() not in kinds:
            raise SynthesisError(f"{path}: the file type must be one of {', '.join(kinds)}")
    for path in [args.out, *args.preview]:
        check_writable(path, SynthesisError)
    outputs = Outputs(("file", args.out), *(("preview", p) for p in args.preview))
    try:
        return _generate_files(args, segments, options, root_path)
    except KeyboardInterrupt as err:
        raise Interrupted(getattr(err, "signum", signal.SIGINT), outputs.outcome()) from None


def _phrasings(args: argparse.Namespace) -> int:
    from core.data.dataset import MotionDataset
    from core.train.diffusion import add_phrasings

    command = getattr(args, "command_line", None)
    bank = add_phrasings(args.diffusion, MotionDataset(args.dataset), args.clip_weights, command=command)
    print(f"{args.diffusion}: {len(bank.texts)} phrasings stored")
    return 0


def _path_request(args: argparse.Namespace, segments):
    """The ``--path`` file's :class:`core.paths.RootPath` (None without one), checked against the request."""
    if getattr(args, "path", None) is None:
        return None
    from core.errors import PathError
    from core.paths import read_path

    if len(segments) != 1:
        raise PathError("--path follows one prompt along the path; give one prompt, not a chain of segments")
    if args.seconds is not None or args.loop or args.mode != "repeat":
        raise PathError("--path sets the length (the path's length at the prompt's speed, or its times) and plays "
                        "repeat mode: leave out --seconds, --loop and --mode")
    return read_path(args.path)


def _generate_files(args: argparse.Namespace, segments, options, root_path=None) -> int:
    """Generate, then write ``--out`` and the previews (each as ``<name>.part``, renamed when complete)."""
    from core.synthesis import Synthesis

    generator = generator_from_args(args)
    if root_path is not None:
        from core.paths import follow_path

        followed = follow_path(generator, segments[0].prompt, root_path, options, cycle=segments[0].cycle)
        run, result, motion = followed.synthesis, followed.synthesis.result, followed.motion
        for s in followed.segments:
            print(f"path: {s['path_m']:.2f} m in {s['seconds']:.2f} s at a {s['cycle_s']:.2f} s cycle: "
                  f"{s['decoded_m_s']:.2f} m/s against the path's {s['target_m_s']:.2f}")
        print(f"path: the root keeps within {followed.deviation_m['mean']:.3f} m of it on average "
              f"({followed.deviation_m['worst']:.3f} m at worst, at the rounded corners)")
    else:
        run = Synthesis(generator, segments, options)
        _progress(run.run(), "generating", unit="sample")
        result = run.result
        motion = result.motion
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    if args.out.lower().endswith(".bvh"):
        motion.write_bvh(args.out, unit=args.unit)
    else:
        motion.save_npz(args.out)
    from core.preview import animation, filmstrip, prompt_title

    rule = run.generator.autoencoder.contact_rule  # where the rig's feet stand (None: older checkpoints)
    title = prompt_title(segments, options.seed)  # "walk forward (6 s) → wave (4 s) · seed 0"
    for path in args.preview:
        if path.lower().endswith(".gif"):
            animation(motion, path, title=title, rule=rule)
        else:
            filmstrip(motion, path, frames=8, title=title, rule=rule)
    for line in segment_lines(result):
        print(line)
    print(f"{args.out}: {motion.num_frames} frames at {motion.fps:g} fps ({motion.seconds:.2f} s)"
          + "".join(f", {p}" for p in args.preview))
    return 0


def segment_lines(result) -> list[str]:
    """One line per segment of a :class:`core.synthesis.SynthesisResult`: its first frame (0-based: the
    motion's own frame index), its length in frames, cycle, mode and prompt (``generate`` and the batch)."""
    return [f"{s['start_frame']:>6}  {s['frames']:>6} frames  cycle {s['cycle_s']:.2f} s  "
            f"{'once' if s.get('once') else s['mode']}{' loop' if s['loop'] else ''}  {s['prompt']!r}"
            + (f", read as {s['understood']!r}" if s.get("understood") and s["understood"] != s["prompt"] else "")
            for s in result.segments]


def _canonical_rig(folder: str | None):
    """The canonical rig and its leaf frames ``(J, 3, 3)`` or None: the skeleton in the autoencoder
    checkpoint's ``config.json`` and the frames its data holds hands and toes in (read without torch)."""
    from core.checkpoint import read_config, shipped
    from core.errors import CheckpointError, SkeletonError
    from core.skeleton import Skeleton, leaf_rest_of

    folder = folder or shipped("autoencoder")
    meta = read_config(folder, "autoencoder")
    if not isinstance(meta.get("skeleton"), dict):
        raise CheckpointError(f"{folder}: its config.json holds no skeleton")
    try:
        skeleton = Skeleton.from_dict(meta["skeleton"])
        return skeleton, leaf_rest_of(meta.get("dataset"), skeleton)
    except SkeletonError as err:
        raise CheckpointError(f"{folder}: {err}") from None


def _retarget(args: argparse.Namespace) -> int:
    """``python -m core retarget IN.bvh --to RIG.bvh --out OUT.bvh``: IN's motion on RIG's skeleton."""
    from core.bvh import read_bvh, write_bvh
    from core.cleanup import CleanupConfig
    from core.errors import RetargetError
    from core.motion import Motion
    from core.retarget import BoneMap, bvh_to_canonical, is_canonical, map_skeleton, retarget

    if os.path.splitext(args.out)[1].lower() != ".bvh":
        raise RetargetError(f"{args.out}: the output must be a .bvh file")
    check_writable(args.out, RetargetError)
    source, rig = read_bvh(args.input), read_bvh(args.to)
    canonical, leaf_rest = _canonical_rig(args.autoencoder)
    target = rig.skeleton()  # every joint of RIG, its OFFSETs the rest pose (its zero pose)
    if args.map:
        bone_map = BoneMap.load(args.map)  # its errors name the map file
    else:
        try:
            bone_map = map_skeleton(target.names, target.parents, target.rest_positions())
        except RetargetError as err:
            raise RetargetError(f"{args.to}: {err}") from None
    if is_canonical(*source.topology()):
        motion, came = Motion.from_bvh(source), "the canonical rig"
    else:
        try:
            motion, in_map = bvh_to_canonical(source, canonical, leaf_rest=leaf_rest)
        except RetargetError as err:
            raise RetargetError(f"{args.input}: {err}") from None
        came = f"mapped {in_map.describe()}"
    try:
        out = retarget(motion, target, bone_map, cleanup=CleanupConfig() if args.cleanup else None,
                       leaf_rest=leaf_rest)
    except RetargetError as err:
        raise RetargetError(f"{args.to}: {err}") from None
    outputs = Outputs(("file", args.out))
    try:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        write_bvh(rig.with_motion(out.rotations, out.root_positions, 1.0 / out.fps), args.out)
    except KeyboardInterrupt as err:
        raise Interrupted(getattr(err, "signum", signal.SIGINT), outputs.outcome()) from None
    print(f"{args.input}: {motion.num_frames} frames at {motion.fps:g} fps, {came}")
    print(f"{args.to}: mapped {bone_map.describe()}{', from ' + args.map if args.map else ''}")
    print(f"{args.out}: {out.num_frames} frames on {os.path.basename(args.to)}'s skeleton "
          f"({target.num_joints} joints), feet {'planted' if args.cleanup else 'as they were'}")
    return 0


def _train_arguments(p: argparse.ArgumentParser, kind: str, out_help: str | None = None,
                     config_help: str = "named config: tiny, default (ships), paper") -> None:
    p.add_argument("--config", default="default", help=config_help)
    p.add_argument("--set", action="append", default=[], metavar="[model.|train.]KEY=VALUE",
                   help="override a field of the model config (model.KEY) or the training config (train.KEY), "
                        "repeatable, e.g. --set train.steps=2000 --set model.width=128; a bare KEY goes to the "
                        "one config that has it")
    p.add_argument("--dataset", help="dataset cache folder (default: the one `data build` writes)")
    p.add_argument("--out", help=out_help or f"checkpoint folder to write (default: models/{kind}, the shipped one)")
    p.add_argument("--work", help=f"folder of the resume file (default: $DIFFPHASE_CACHE/runs/{kind}-NAME)")
    p.add_argument("--fresh", action="store_true", help="ignore an existing resume file")
    g = p.add_argument_group("compute", "where the training runs; under torchrun every process trains data-parallel "
                                        "and the batch a step learns from stays the config's batch_size")
    g.add_argument("--device", choices=["cpu", "cuda", "auto"], default="cpu",
                   help="cpu (default), cuda (GPU LOCAL_RANK under torchrun) or auto (cuda where there is a GPU)")
    g.add_argument("--precision", choices=["auto", "fp32", "bf16"], default="auto",
                   help="bf16 autocast of the networks on GPUs that have it (auto, the default), or fp32")
    g.add_argument("--micro-batch-size", type=int, default=0, metavar="N",
                   help="rows of each process's share of a batch that go through the model at a time, the "
                        "gradients accumulated (default 0: the whole share)")
    g.add_argument("--workers", type=int, default=0, metavar="N",
                   help="DataLoader worker processes building the batches (default 0: in the training process)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m core", description="DiffusionPhase core tools")
    sub = parser.add_subparsers(dest="command", required=True)
    data = sub.add_parser("data", help="motion datasets").add_subparsers(dest="data_command", required=True)
    b = data.add_parser("build", help="build the dataset cache from BVH clips")
    b.add_argument("--source", action="append", help="Bandai archive (.tar.xz), Bandai folder, the extra-motion "
                   "archive or a folder in its layout (ACCAD BVH, CMU ASF/AMC, DeepMimic JSON), a HumanML3D folder "
                   "(new_joints/ + texts/), or BVH folder with "
                   "captions.json/.csv; repeat it to build one cache of several sources ('bandai' and 'extra' name "
                   "the two archives in ../shared/data); clips of other humanoid skeletons are retargeted onto "
                   "the canonical rig (default: ../shared/data/bandai-namco-motion.tar.xz)")
    b.add_argument("--out", help="cache folder (default: $DIFFPHASE_CACHE/bandai-20fps or "
                   "~/.cache/diffusionphase/bandai-20fps)")
    b.add_argument("--fps", type=float, help="frame rate of the representation (default 20)")
    b.add_argument("--unit", choices=["auto", "m", "cm", "mm", "inch"], help="BVH length unit")
    b.add_argument("--workers", type=int, default=None, help="worker processes (default 2)")
    b.add_argument("--strict", action="store_true", help="stop at the first unusable clip")
    b.set_defaults(func=_data_build)

    train = sub.add_parser("train", help="train a model").add_subparsers(dest="train_command", required=True)
    te = train.add_parser("evaluator", help="the text/motion evaluator of the metrics (suppl. C)")
    _train_arguments(te, "evaluator")
    te.set_defaults(func=_train_evaluator)
    ta = train.add_parser("autoencoder", help="the periodic phase autoencoder (paper 3.2)")
    _train_arguments(ta, "autoencoder")
    ta.set_defaults(func=_train_autoencoder)
    td = train.add_parser("diffusion", help="the text- and pose-conditioned phase diffusion (paper 3.3)")
    _train_arguments(td, "diffusion")
    td.add_argument("--autoencoder", help="frozen autoencoder checkpoint (default: models/autoencoder)")
    td.add_argument("--clip-weights", help="ViT-B/32 weights file, for --set text_encoder=clip (config paper)")
    td.set_defaults(func=_train_diffusion)
    tt = train.add_parser("travel", help="fit the travel head (the turn and travel a prompt means) onto a "
                          "diffusion checkpoint, the rest of it unchanged")
    _train_arguments(tt, "travel", out_help="checkpoint folder to write (default: the --diffusion folder, rewritten "
                     "with the head)")
    tt.add_argument("--diffusion", help="the diffusion checkpoint to fit the head onto (default: models/diffusion)")
    tt.add_argument("--clip-weights", help="ViT-B/32 weights file, for a diffusion that reads CLIP embeddings")
    tt.set_defaults(func=_train_travel)
    tb = train.add_parser("baseline", help="the MDM-style motion-space diffusion baseline (issue 20), to compare "
                          "with; its weights do not ship")
    _train_arguments(tb, "baseline", out_help="checkpoint folder to write (default: WORK/model, i.e. "
                     "$DIFFPHASE_CACHE/runs/baseline-NAME/model, outside the repository: the baseline's weights do "
                     "not ship with the extension)",
                     config_help="named config: tiny (tests), default (the CPU comparison, about the training time "
                     "of the default diffusion), paper")
    tb.add_argument("--clip-weights", help="ViT-B/32 weights file, for the clip text encoder (config paper)")
    tb.set_defaults(func=_train_baseline)

    ph = sub.add_parser("phrasings", help="store in a diffusion checkpoint the captions it trained on, which "
                        "prompts are read as (core.phrasings; runs since store them themselves)")
    ph.add_argument("--diffusion", required=True, help="the diffusion checkpoint folder to rewrite")
    ph.add_argument("--dataset", required=True, help="the dataset cache it was trained on")
    ph.add_argument("--clip-weights", help="ViT-B/32 weights file, for a diffusion that reads CLIP embeddings")
    ph.set_defaults(func=_phrasings)

    g = sub.add_parser("generate", help="make a motion from prompts (BVH or npz, with previews)")
    add_request_arguments(g)
    g.add_argument("--out", required=True, help="output file: .bvh or .npz")
    g.add_argument("--path", metavar="FILE", help="follow a root path: a CSV (x,z[,t] rows, metres, Y up) or JSON "
                   "({\"points\": [[x, z], ...], \"times\": [...]}) of points; the prompt's locomotion walks "
                   "it, facing along it, its speed matched by the cycle length (one prompt, no --seconds)")
    g.add_argument("--unit", choices=["m", "cm", "mm", "inch"], default="m",
                   help="BVH length unit (default m: Blender's BVH importer reads it at its defaults; "
                        "cm for MotionBuilder / Maya). Always Y up, the figure facing +Z")
    g.add_argument("--preview", action="append", default=[], metavar="FILE",
                   help="also draw the skeleton: a filmstrip .png or an animated .gif (repeatable)")
    g.set_defaults(func=_generate)

    r = sub.add_parser("retarget", help="put a motion on another BVH skeleton (Mixamo, CMU, any humanoid)",
                       description="Write IN's motion onto RIG's skeleton: the same joint names, hierarchy, "
                                   "OFFSETs and channels as RIG, each mapped bone keeping its world-space "
                                   "rotation (core.retarget).")
    r.add_argument("input", metavar="IN.bvh", help="the motion: on the canonical rig (what generate writes) "
                                                    "or on any humanoid skeleton")
    r.add_argument("--to", required=True, metavar="RIG.bvh",
                   help="a BVH of the skeleton to write onto (its zero pose is its rest pose; its frames are not read)")
    r.add_argument("--out", required=True, metavar="OUT.bvh", help="the BVH file to write")
    r.add_argument("--map", metavar="MAP.json", help="RIG's bone map (core.retarget.BoneMap JSON) instead of "
                                                      "the one found from its names and rest pose")
    r.add_argument("--no-cleanup", dest="cleanup", action="store_false",
                   help="do not plant the feet on RIG's legs (core.cleanup; on by default)")
    r.add_argument("--autoencoder", help="checkpoint whose rig is the canonical one and whose leaf frames (hands, "
                                         "toes) a canonical IN holds (default: models/autoencoder; only its "
                                         "config.json is read)")
    r.set_defaults(func=_retarget)

    ev = sub.add_parser("eval", help="evaluate motion").add_subparsers(dest="eval_command", required=True)
    er = ev.add_parser("real", help='the "Real" row of Table 1, probe accuracies and metric checks')
    er.add_argument("--evaluator", help="evaluator checkpoint folder (default: models/evaluator)")
    er.add_argument("--dataset", help="dataset cache folder")
    er.add_argument("--split", default="test", choices=["test", "val"])
    er.add_argument("--replications", type=int, default=20, help="seeded rounds for the 95%% CI (default 20)")
    er.add_argument("--seed", type=int, default=0)
    er.add_argument("--batch-size", type=int, default=32, help="R-precision batch (default 32: 1 true + 31)")
    er.add_argument("--diversity-times", type=int, default=300, help="random pairs for Diversity (default 300)")
    er.add_argument("--no-checks", action="store_true",
                    help="skip the rows of deliberately degraded real motion")
    er.add_argument("--out", default="benchmarks/results/eval_real.json", help="result file")
    er.set_defaults(func=_eval_real)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv[2:]
    args.command_line = "python -m core " + " ".join(shlex.quote(a) for a in argv)  # as typed, for cards
    try:
        with interrupt_signals():
            return args.func(args)
    except DiffusionPhaseError as err:
        print(f"error{_who()}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        outcome = getattr(err, "outcome", "nothing was written") if _rank() == 0 else "rank 0 reports what was written"
        print(f"interrupted{_who()}; {outcome}", file=sys.stderr)
        return getattr(err, "exit_status", 130)


def _who() -> str:
    """`` (rank N)`` in the messages of a torchrun process other than rank 0."""
    return f" (rank {_rank()})" if _rank() else ""
