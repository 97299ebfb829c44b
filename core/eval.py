"""Score a text-to-motion generator with the evaluator (the paper's Table 1 protocol).

A *generator* is any callable ``generator(prompt, length, seed) -> motion``
where ``length`` is in frames at the dataset's rate (20 fps) and the result
is a :class:`core.motion.Motion` (any frame rate: it is resampled) or a
``(T, D)`` feature array.  A generator may also have a
``generate_batch(prompts, lengths, seeds) -> list`` method, used instead when
present so models can batch their sampling.

:class:`Evaluation` runs the protocol: in each of ``replications`` seeded
rounds, every clip of the split (and its mirror image) gets one of its
captions at random and a window of at most ``max_frames`` frames (196, the
default length); the generator is asked for that prompt and length (or for
``length`` frames when set); the motions and prompts are embedded, and:

* R-precision top-1/2/3 and MM-Dist over shuffled batches of 32,
* FID against the train split's real motions (the Real row's FID is then
  "test vs train"; generators also get ``fid_test``, against this round's
  real test windows),
* Diversity over 300 random pairs,
* MultiModality (generators only): ``mm_prompts`` prompts × ``mm_repeats``
  generations, ``mm_times`` pairs each,
* content and style accuracy of the evaluator's probe on the motion
  embeddings, against the labels of the prompt,
* two direct quality figures the embedding metrics miss: jitter (mean joint
  acceleration, mm/frame², root-relative) and foot skating (mm/frame of a
  grounded foot), both from forward kinematics of the motion,

each reported as mean and 95% confidence interval over the rounds.
``score_last`` scores only the last N frames of each motion (the paper's
length experiment: generate 5 × 196 frames, score the last 196);
``length_multiple`` asks each motion k times its real window's length and
scores its last window's length (the same experiment, per sample).

Usage::

    from core.eval import evaluate
    result = evaluate(my_generator, name="MyModel")   # shipped evaluator, test split
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from core import metrics
from core.data.captions import canonical_style
from core.data.dataset import Clip, MotionDataset
from core.errors import ConfigError, GeneratorError, MetricError
from core.evaluator import Evaluator
from core.features import VELOCITY_BLOCKS, decode
from core.motion import Motion

Generator = Callable[[str, int, int], "Motion | np.ndarray"]


@dataclass(frozen=True)
class EvalConfig:
    """The protocol's knobs (defaults are the reference protocol's).

    Attributes:
        split: clips that give prompts, lengths and the real motions.
        mirror: also use each clip's mirror image (twice the samples).
        replications: seeded rounds; the CI is over these.
        batch_size: R-precision batch (1 true + 31 others).
        diversity_times: pairs for Diversity.
        mm_prompts, mm_repeats, mm_times: MultiModality's prompts, generations
            per prompt and pairs per prompt (0 prompts: skip it).
        max_frames: the longest real window, the default length.
        length: frames asked of a generator; None: each real window's length.
        score_last: score only the last this many frames of each motion.
        length_multiple: ask each motion ``k`` times its real window's length and score its last
            window's length of frames (the paper's "3x default length", per sample); None: off.  Not
            with ``length`` or ``score_last``.
        seed: seeds everything drawn here, and the generator's seeds.
    """

    split: str = "test"
    mirror: bool = True
    replications: int = 20
    batch_size: int = 32
    diversity_times: int = 300
    mm_prompts: int = 100
    mm_repeats: int = 30
    mm_times: int = 10
    max_frames: int = 196
    length: int | None = None
    score_last: int | None = None
    length_multiple: int | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        k = self.length_multiple
        if k is not None:
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                raise ConfigError(f"length_multiple must be a whole number of 1 or more, not {k!r}")
            if self.length is not None or self.score_last is not None:
                raise ConfigError("length_multiple sets each motion's length and scored window: "
                                  "give it without length and score_last")

    def asked(self, real_frames: int) -> int:
        """Frames asked of a generator for a real window of ``real_frames``."""
        if self.length_multiple is not None:
            return self.length_multiple * real_frames
        return self.length or real_frames


@dataclass(frozen=True)
class Sample:
    """One prompt of a round: its caption, labels and the real window ``(T, D)``."""

    clip: str
    prompt: str
    content: str
    style: str
    real: np.ndarray
    start: int = 0


def window_start(length: int, max_frames: int, rng: np.random.Generator) -> int:
    """Start of a random window of ``min(length, max_frames)`` frames."""
    return int(rng.integers(0, length - min(length, max_frames) + 1))


def window(features: np.ndarray, max_frames: int, rng: np.random.Generator) -> np.ndarray:
    """A random window of ``min(T, max_frames)`` frames of ``features (T, D)``."""
    start = window_start(len(features), max_frames, rng)
    return features[start:start + max_frames]


def draw_samples(clips: list[Clip], max_frames: int, rng: np.random.Generator) -> list[Sample]:
    """One random caption and window per clip."""
    out = []
    for c in clips:
        prompt = c.captions[int(rng.integers(len(c.captions)))]
        start = window_start(len(c.features), max_frames, rng)
        out.append(Sample(c.name, prompt, c.content, c.style, c.features[start:start + max_frames], start))
    return out


def to_features(out, dataset: MotionDataset, what: str) -> np.ndarray:
    """``(T, D)`` features at the dataset's rate from a generator's output."""
    from core.features import encode

    if isinstance(out, Motion):
        if out.skeleton.num_joints != dataset.layout.num_joints:
            raise GeneratorError(f"{what}: the motion has {out.skeleton.num_joints} joints, "
                                 f"the evaluator's rig has {dataset.layout.num_joints}")
        if abs(out.fps - dataset.fps) > 1e-6:
            out = out.resampled(dataset.fps)
        feats = encode(out)
    elif isinstance(out, np.ndarray):
        feats = out
    else:
        raise GeneratorError(f"{what}: a generator must return a Motion or a (T, D) array, "
                             f"got {type(out).__name__}")
    if feats.ndim != 2 or feats.shape[1] != dataset.layout.dim or len(feats) < 1:
        raise GeneratorError(f"{what}: expected (T >= 1, {dataset.layout.dim}) features, got {feats.shape}")
    if not np.isfinite(feats).all():
        raise GeneratorError(f"{what}: the motion holds NaN or infinite values")
    return np.asarray(feats, np.float32)


def _generate(generator, prompts: list[str], lengths: list[int], seeds: list[int],
              dataset: MotionDataset) -> list[np.ndarray]:
    if hasattr(generator, "generate_batch"):
        outs = list(generator.generate_batch(prompts, lengths, seeds))
        if len(outs) != len(prompts):
            raise GeneratorError(f"generate_batch returned {len(outs)} motions for {len(prompts)} prompts")
    else:
        outs = [generator(p, n, s) for p, n, s in zip(prompts, lengths, seeds)]
    return [to_features(o, dataset, f"prompt {p!r}") for o, p in zip(outs, prompts)]


class Evaluation:
    """One row of the table: the real motions (``generator=None``) or a generator's.

    ``reconstruct(clip, start, length) -> (length, D)`` instead scores a
    function of each real window (an autoencoder's reconstruction, say): it
    replaces the real motion and keeps its prompt.

    :meth:`run` yields ``(done, total)`` (generator calls, or rounds for the
    Real row) and sets :attr:`result`.
    """

    def __init__(self, evaluator: Evaluator, dataset: MotionDataset, config: EvalConfig = EvalConfig(),
                 generator: Generator | None = None, name: str | None = None, chunk: int = 64,
                 reconstruct: Callable[[Clip, int, int], np.ndarray] | None = None):
        if generator is not None and reconstruct is not None:
            raise ValueError("give a generator or a reconstruction, not both")
        self.evaluator = evaluator
        self.dataset = dataset
        self.config = config
        self.generator = generator
        self.reconstruct = reconstruct
        self.name = name or ("Real" if generator is None else getattr(generator, "name", "generator"))
        self.chunk = chunk
        self.clips = dataset.clips(config.split, mirror=config.mirror)
        self.by_name = {c.name: c for c in self.clips}
        if len(self.clips) < max(config.batch_size, 2):
            raise MetricError(f"the {config.split} split has {len(self.clips)} samples; "
                              f"the protocol needs at least {config.batch_size}")
        self.result: dict | None = None
        self._reference: np.ndarray | None = None

    def reference_embeddings(self) -> np.ndarray:
        """``(N, E)`` embeddings of the train split's real motions (the FID reference)."""
        if self._reference is None:
            rng = np.random.default_rng([self.config.seed, 999])
            train = self.dataset.clips("train", mirror=self.config.mirror)
            wins = [window(c.features, self.config.max_frames, rng) for c in train]
            self._reference = self.evaluator.embed_features(self._scored(wins))
        return self._reference

    def _scored(self, feats: list[np.ndarray], samples: list[Sample] | None = None) -> list[np.ndarray]:
        """What is scored of each motion: its last ``score_last`` frames, or with ``length_multiple``
        the last ``len(real window)`` of the motion made for each of ``samples``."""
        cfg = self.config
        if cfg.length_multiple is not None and samples is not None:
            return [f[-len(s.real):] for f, s in zip(feats, samples)]
        n = cfg.score_last
        return feats if n is None else [f[-n:] for f in feats]

    def _seed(self, round_: int, index: int, repeat: int = 0) -> int:
        return int(np.random.default_rng([self.config.seed, round_, index, repeat]).integers(2**31 - 1))

    def total(self) -> int:
        cfg = self.config
        if self.generator is None:
            return cfg.replications
        return cfg.replications * (len(self.clips) + min(cfg.mm_prompts, len(self.clips)) * cfg.mm_repeats)

    def run(self):
        cfg, ev = self.config, self.evaluator
        t0 = time.perf_counter()
        total = self.total()
        done = 0
        yield done, total
        ref = self.reference_embeddings()
        rounds = []
        for r in range(cfg.replications):
            rng = np.random.default_rng([cfg.seed, r])
            samples = draw_samples(self.clips, cfg.max_frames, rng)
            prompts = [s.prompt for s in samples]
            real = [s.real for s in samples]
            if self.generator is None:
                motions = real
                if self.reconstruct is not None:
                    motions = [to_features(self.reconstruct(self.by_name[s.clip], s.start, len(s.real)),
                                           self.dataset, f"reconstruction of {s.clip}") for s in samples]
                done += 1
                yield done, total
            else:
                motions = []
                for i in range(0, len(samples), self.chunk):
                    part = samples[i:i + self.chunk]
                    lengths = [cfg.asked(len(s.real)) for s in part]
                    seeds = [self._seed(r, i + j) for j in range(len(part))]
                    motions += _generate(self.generator, [s.prompt for s in part], lengths, seeds, self.dataset)
                    done += len(part)
                    yield done, total
            scored = self._scored(motions, samples)  # (a reconstruction is its real window's length)
            emb_m = ev.embed_features(scored)  # (N, E)
            emb_t = ev.embed_prompts(prompts)  # (N, E)
            row = self._round_metrics(r, samples, scored, emb_m, emb_t, ref)
            if self.generator is not None or self.reconstruct is not None:
                row["fid_test"] = metrics.fid(emb_m, ev.embed_features(self._scored(real)))
            if self.generator is not None and cfg.mm_prompts > 0:
                mm_rng = np.random.default_rng([cfg.seed, r, 7])
                pick = mm_rng.choice(len(samples), min(cfg.mm_prompts, len(samples)), replace=False)
                reps = []
                for i in pick:
                    s = samples[i]
                    n = cfg.asked(len(s.real))
                    gen = _generate(self.generator, [s.prompt] * cfg.mm_repeats, [n] * cfg.mm_repeats,
                                    [self._seed(r, int(i), k + 1) for k in range(cfg.mm_repeats)],
                                    self.dataset)
                    reps.append(ev.embed_features(self._scored(gen, [s] * cfg.mm_repeats)))
                    done += cfg.mm_repeats
                    yield done, total
                row["multimodality"] = metrics.multimodality(np.stack(reps), mm_rng, cfg.mm_times)
            rounds.append(row)
        self.result = self._summarise(rounds, time.perf_counter() - t0)

    def _round_metrics(self, r: int, samples: list[Sample], motions: list[np.ndarray], emb_m: np.ndarray,
                       emb_t: np.ndarray, ref: np.ndarray) -> dict:
        cfg, ev = self.config, self.evaluator
        prec, mm = metrics.r_precision(emb_t, emb_m, np.random.default_rng([cfg.seed, r, 1]), cfg.batch_size)
        labels = np.array([f"{s.content}|{s.style}" for s in samples])
        ceiling = metrics.label_ceiling(labels, np.random.default_rng([cfg.seed, r, 1]), cfg.batch_size)
        row = {f"r_precision_top{k + 1}": float(prec[k]) for k in range(3)}
        row.update({f"label_ceiling_top{k + 1}": float(ceiling[k]) for k in range(3)})
        row["mm_dist"] = mm
        row["fid"] = metrics.fid(emb_m, ref)
        row["diversity"] = metrics.diversity(emb_m, np.random.default_rng([cfg.seed, r, 2]), cfg.diversity_times)
        accel, skate = [], []
        for f in motions:
            pos = decode(f, self.dataset.skeleton, self.dataset.fps).positions()  # (T, J, 3)
            accel.append(metrics.joint_acceleration_mm(pos))
            skate.append(metrics.foot_skate_mm(pos, self.dataset.layout.contact_joints))
        row["accel_mm"] = float(np.mean(accel))
        row["foot_skate_mm"] = float(np.mean(skate))
        # Per content too: walks and runs dominate the means, and hide what in-place motion does.
        by_content = {}
        for content in sorted({s.content for s in samples}):
            idx = [i for i, s in enumerate(samples) if s.content == content]
            by_content[content] = {"accel_mm": float(np.mean([accel[i] for i in idx])),
                                   "foot_skate_mm": float(np.mean([skate[i] for i in idx])), "samples": len(idx)}
        row["by_content"] = by_content
        if ev.contents and ev.styles:
            contents, styles = ev.classify(emb_m)
            known_c = [i for i, s in enumerate(samples) if s.content in ev.contents]
            # A style two corpora name differently ("old", "elderly") is one style here.
            known_s = [i for i, s in enumerate(samples) if canonical_style(s.style) in ev.known_styles]
            row["probe_content_accuracy"] = float(np.mean([contents[i] == samples[i].content for i in known_c]))
            row["probe_style_accuracy"] = float(np.mean([styles[i] == canonical_style(samples[i].style)
                                                         for i in known_s]))
        return row

    def _summarise(self, rounds: list[dict], seconds: float) -> dict:
        keys = [k for k in rounds[0] if k != "by_content"]
        summary = {}
        for k in keys:
            mean, ci = metrics.confidence_interval([row[k] for row in rounds])
            summary[k] = {"mean": mean, "ci95": ci}
        contents = sorted({c for row in rounds for c in row.get("by_content", {})})
        per_content = {}
        for c in contents:
            cells = [row["by_content"][c] for row in rounds if c in row.get("by_content", {})]
            per_content[c] = {k: float(np.mean([cell[k] for cell in cells])) for k in ("accel_mm", "foot_skate_mm")}
            per_content[c]["samples"] = int(np.mean([cell["samples"] for cell in cells]))
        n_used = len(self.clips) // self.config.batch_size * self.config.batch_size
        return {
            "name": self.name, "split": self.config.split, "samples": len(self.clips),
            "r_precision_samples": n_used, "config": dataclasses.asdict(self.config),
            "chance_r_precision": metrics.chance_r_precision(self.config.batch_size).tolist(),
            "metrics": summary, "by_content": per_content, "rounds": rounds, "seconds": round(seconds, 2),
        }


def evaluate(generator: Generator | None = None, evaluator: Evaluator | str | None = None,
             dataset: MotionDataset | str | None = None, config: EvalConfig = EvalConfig(),
             name: str | None = None) -> dict:
    """Run :class:`Evaluation` to the end and return its result.

    Args:
        generator: the model under test; None scores the real motions.
        evaluator: an :class:`Evaluator`, a checkpoint folder, or None for the shipped one.
        dataset: a :class:`MotionDataset`, a cache folder, or None for the default cache.
    """
    from core.checkpoint import shipped
    from core.data.build import default_dataset_dir

    if not isinstance(evaluator, Evaluator):
        evaluator = Evaluator.load(evaluator or shipped("evaluator"))
    if not isinstance(dataset, MotionDataset):
        dataset = MotionDataset(dataset or default_dataset_dir())
    run = Evaluation(evaluator, dataset, config, generator, name)
    for _ in run.run():
        pass
    return run.result


class RetrievalGenerator:
    """A baseline generator: a real clip of ``split`` whose captions hold the prompt.

    Prompts no clip has get a random clip (long enough for the length asked, where one is).
    ``transform(features, rng)``
    degrades the clip (used to check that each metric reacts to what it
    should).  Useful as the "retrieve from the test set" upper reference and,
    with ``split='train'``, as a nearest-caption retrieval baseline.
    """

    def __init__(self, dataset: MotionDataset, split: str = "test", mirror: bool = True,
                 transform: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None = None,
                 name: str = "retrieval"):
        self.clips = dataset.clips(split, mirror=mirror)
        self.by_caption: dict[str, list[int]] = {}
        for i, c in enumerate(self.clips):
            for cap in c.captions:
                self.by_caption.setdefault(cap, []).append(i)
        self.transform = transform
        self.name = name

    def __call__(self, prompt: str, length: int, seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        pool = self.by_caption.get(prompt) or [i for i, c in enumerate(self.clips) if len(c.features) >= length] \
            or range(len(self.clips))
        feats = self.clips[int(rng.choice(list(pool)))].features
        if len(feats) >= length:
            start = int(rng.integers(0, len(feats) - length + 1))
            feats = feats[start:start + length]
        else:  # play the clip again until the length asked for (features are relative, so it continues)
            feats = np.concatenate([feats] * (-(-length // len(feats))))[:length]
        if self.transform is not None:
            feats = self.transform(np.array(feats), rng)
        return np.asarray(feats, np.float32)


def sanity_generators(dataset: MotionDataset, split: str = "test") -> dict[str, RetrievalGenerator]:
    """Deliberately good and bad "generators" made of real clips, to check each metric reacts.

    * ``retrieved real``: a real clip with the prompt (≈ the Real row),
    * ``wrong text``: a random real clip, whatever the prompt (R-precision → chance, FID ≈ Real),
    * ``jitter``: the right clip plus noise of 0.2 feature-std per frame (FID up),
    * ``frozen``: the right clip's first pose held still (FID and R-precision worse),
    * ``stutter``: the right clip at half its frame rate, each frame shown twice
      (a corruption the evaluator never saw in training; FID up).
    """
    std = dataset.normalizer.std
    sl = dataset.layout.slices

    def jitter(f, rng):
        return f + 0.2 * std * rng.standard_normal(f.shape).astype(np.float32)

    def frozen(f, rng):
        out = np.repeat(f[:1], len(f), axis=0)
        for block in VELOCITY_BLOCKS:
            out[:, sl[block]] = 0.0
        return out

    def wrong(f, rng):
        return f

    def stutter(f, rng):
        out = np.repeat(f[::2], 2, axis=0)[: len(f)]
        for block in VELOCITY_BLOCKS:
            out[1::2, sl[block]] = 0.0  # the repeated frame does not move
            out[0::2, sl[block]] *= 2.0  # the shown frame covers two steps
        return out

    gens = {
        "retrieved real": RetrievalGenerator(dataset, split, name="retrieved real"),
        "wrong text": RetrievalGenerator(dataset, split, transform=wrong, name="wrong text"),
        "jitter": RetrievalGenerator(dataset, split, transform=jitter, name="jitter"),
        "frozen": RetrievalGenerator(dataset, split, transform=frozen, name="frozen"),
        "stutter": RetrievalGenerator(dataset, split, transform=stutter, name="stutter"),
    }
    gens["wrong text"].by_caption = {}  # every prompt falls back to a random clip
    return gens


COLUMNS = (("R@1", "r_precision_top1"), ("R@2", "r_precision_top2"), ("R@3", "r_precision_top3"),
           ("FID", "fid"), ("MM-Dist", "mm_dist"), ("Diversity", "diversity"),
           ("MModality", "multimodality"), ("content", "probe_content_accuracy"),
           ("style", "probe_style_accuracy"), ("Accel", "accel_mm"), ("Skate", "foot_skate_mm"))


def format_table(rows: list[dict]) -> str:
    """The rows as a plain-text table, ``mean±ci95``; chance and label ceiling beneath."""
    def cell(row, key):
        m = row["metrics"].get(key)
        return "-" if m is None else f"{m['mean']:.3f}±{m['ci95']:.3f}"

    header = ["method"] + [c for c, _ in COLUMNS]
    lines = [header] + [[row["name"]] + [cell(row, k) for _, k in COLUMNS] for row in rows]
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    text = ["  ".join(v.ljust(w) for v, w in zip(line, widths)) for line in lines]
    first = rows[0]
    chance = " / ".join(f"{c:.3f}" for c in first["chance_r_precision"])
    ceiling = " / ".join(f"{first['metrics'][f'label_ceiling_top{k}']['mean']:.3f}" for k in (1, 2, 3))
    text.append(f"R-precision top-1/2/3: chance {chance}; label ceiling {ceiling} "
                f"(an oracle that knows only content and style); {first['samples']} samples, "
                f"{first['config']['replications']} rounds")
    return "\n".join(text)


def format_by_content(rows: list[dict]) -> str:
    """Accel and Skate per content, one column pair per row: the means hide in-place contents."""
    contents = sorted({c for row in rows for c in row.get("by_content", {})})
    if not contents:
        return ""
    header = ["content"] + [f"{row['name']} {k}" for row in rows for k in ("Accel", "Skate")]
    lines = [header]
    for c in contents:
        line = [c]
        for row in rows:
            cell = row.get("by_content", {}).get(c)
            line += ["-", "-"] if cell is None else [f"{cell['accel_mm']:.2f}", f"{cell['foot_skate_mm']:.2f}"]
        lines.append(line)
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    return "\n".join("  ".join(v.ljust(w) for v, w in zip(line, widths)) for line in lines)


def embedding_figure(evaluator: Evaluator, dataset: MotionDataset, path: str, split: str = "test",
                     seed: int = 0) -> str:
    """Look at the embedding space: PCA of the split's motion embeddings, by content and by style,
    with the caption embeddings of each label's first caption as stars.  Writes a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    clips = dataset.clips(split, mirror=True)
    samples = draw_samples(clips, EvalConfig.max_frames, rng)
    emb = evaluator.embed_features([s.real for s in samples])
    firsts: dict[tuple[str, str], str] = {}
    for s in samples:
        firsts.setdefault((s.content, s.style), s.prompt)
    text = evaluator.embed_prompts(list(firsts.values()))
    mean = emb.mean(0)
    _, _, vt = np.linalg.svd(emb - mean, full_matrices=False)
    pm, pt = (emb - mean) @ vt[:2].T, (text - mean) @ vt[:2].T
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.5))
    for ax, attr in zip(axes, ("content", "style")):
        names = sorted({getattr(s, attr) for s in samples})
        cmap = plt.get_cmap("tab20", max(len(names), 1))
        for i, name in enumerate(names):
            idx = [j for j, s in enumerate(samples) if getattr(s, attr) == name]
            ax.scatter(pm[idx, 0], pm[idx, 1], s=10, color=cmap(i), label=name, alpha=0.7)
            tidx = [j for j, key in enumerate(firsts) if (key[0] if attr == "content" else key[1]) == name]
            ax.scatter(pt[tidx, 0], pt[tidx, 1], s=90, marker="*", color=cmap(i), edgecolor="k", linewidth=0.5)
        ax.set_title(f"{split} motion embeddings (dots) and captions (stars), by {attr}")
        ax.legend(fontsize=7, markerscale=1.5, loc="best", ncol=2)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
