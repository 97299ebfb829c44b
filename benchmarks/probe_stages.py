"""Where the motion side of free phrasing is lost: the evaluator's content and style probe, stage by stage.

For the clips of a split (those whose content the evaluator has a class for) the probe is asked about
four motions of each clip, every one ``--seconds`` long at the models' 20 fps:

* ``real``: the clip's own first ``--seconds`` (the probe's ceiling);
* ``segment``: the real frames of the clip's primary segment (the whole clip for an action done
  once, as ``oracle`` takes it), repeated: what the segment choice leaves of the clip, before any model;
* ``reconstructed``: the autoencoder's own reconstruction of the clip (encoder and decoder on its
  primary segment, with the lead-in and lead-out, as in training), its first ``--seconds``;
* ``oracle``: the clip's primary segment encoded by the autoencoder and played by the generator as a
  sampled latent is played (:meth:`core.generator.PhaseGenerator.decode`, band limit and all): what the
  generator makes if the diffusion sampled exactly the clip's own latent: the ceiling of the phase
  representation as the product plays it.  A clip of an action the diffusion was trained to do once
  (its checkpoint's ``one_off_contents``) is encoded whole, as one period, and played once, as such
  a sample is played;
* ``caption``: generated from one of the clip's own captions (the dataset's phrasing; seeded), clean-up
  off, as ``benchmarks/free_phrasing.py`` generates: what the diffusion makes of text it trained on;
* the held-out phrasings are the last stage, ``benchmarks/free_phrasing.py``.

``--one-off CONTENT ...`` adds, for the clips of those contents (actions done once, such as raising a
hand), the probe's content accuracy on other ways of playing them: each of the clip's latents played
periodically (the primary segment, the longest of its segments, the whole clip encoded as one period),
the whole clip played once and then held, and the motion generated from its caption behind a
cross-fade from the clip's first frame (a lead-in from rest).

The gap from one stage to the next says which part of the chain to improve: the segment choice
(``real`` → ``segment``), the autoencoder (``segment`` → ``reconstructed`` → ``oracle``), the diffusion
(``oracle`` → ``caption``) or the text understanding (``caption`` → free phrasing).  Per stage: content and style accuracy, per content and per style, and
the most common confusions.  Each run is kept under its ``--tag``.

    .venv/bin/python benchmarks/probe_stages.py --dataset DIR [--split val] [--clips 300]
        [--corpus dataset-1] [--diffusion DIR --autoencoder DIR --evaluator DIR] [--tag shipped]

writes ``benchmarks/results/probe_stages.json``.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from reporting import write_tagged  # noqa: E402

STAGES = ("real", "segment", "reconstructed", "oracle", "caption")


def stage_scores(contents: list[str], styles: list[str], labels: list[tuple[str, str]],
                 confusions: int = 8) -> dict:
    """Accuracy of probe predictions against ``(content, style)`` labels (style "" is not scored).

    Returns ``{"content": {"right", "scored", "accuracy"}, "style": {...}, "per_content": {name: acc},
    "per_style": {name: acc}, "confused_content": [[true, predicted, n], ...], "confused_style": [...]}``.
    """
    if not (len(contents) == len(styles) == len(labels)):
        raise ValueError(f"{len(contents)} content and {len(styles)} style predictions for {len(labels)} labels")
    out = {}
    for k, key, pred in ((0, "content", contents), (1, "style", styles)):
        pairs = [(lab[k], p) for lab, p in zip(labels, pred) if lab[k]]
        right = sum(t == p for t, p in pairs)
        out[key] = {"right": right, "scored": len(pairs), "accuracy": round(right / len(pairs), 4) if pairs else None}
        per = collections.defaultdict(list)
        for t, p in pairs:
            per[t].append(t == p)
        out[f"per_{key}"] = {t: round(float(np.mean(v)), 4) for t, v in sorted(per.items())}
        wrong = collections.Counter((t, p) for t, p in pairs if t != p)
        out[f"confused_{key}"] = [[t, p, n] for (t, p), n in wrong.most_common(confusions)]
    return out


def one_off_of(generator) -> tuple[str, ...]:
    """The contents the generator's diffusion was trained to play once (none for older models)."""
    from core.segments import trained_one_off

    return trained_one_off(generator.denoiser)


def oracle_features(generator, clips, seconds: float) -> tuple[list, list[int]]:
    """``(features, clip_index)``: each clip's primary segment, encoded and played for ``seconds`` as
    the generator plays a sampled latent (``(frames, D)`` arrays), and the clip each came from.  A clip
    of an action the diffusion plays once (:func:`one_off_of`) is encoded whole and played once."""
    from core.segments import played_once
    from core.train.diffusion import segment_table

    once = one_off_of(generator)
    table = segment_table(played_once(clips, once), generator.autoencoder, generator.fps, top=1)
    frames = max(2, int(round(seconds * generator.fps)))
    held = np.array([clips[int(i)].content in once for i in table.clip])
    feats = generator.decode(table.latent, table.cycle.numpy().astype(np.float64), frames, once=held).numpy()
    return list(feats), [int(i) for i in table.clip]


def segment_features(generator, clips, seconds: float) -> list:
    """Each clip's primary segment (its whole length for an action the diffusion plays once, as
    :func:`oracle_features` takes it), real frames repeated for ``seconds``: ``(frames, D)`` arrays."""
    from core.segments import played_once

    frames = max(2, int(round(seconds * generator.fps)))
    out = []
    for c in played_once(clips, one_off_of(generator)):
        a, b = c.segments[0]
        seg = np.asarray(c.features[a:b + 1])
        out.append(np.concatenate([seg] * int(np.ceil(frames / len(seg))))[:frames])
    return out


def reconstructed_features(generator, clips, seconds: float) -> list:
    """The autoencoder's reconstruction of each clip around its primary segment (as in training, and
    the whole clip as one period for an action done once): the first ``seconds`` of it."""
    from core.autoencoder import reconstruct
    from core.segments import played_once

    frames = max(2, int(round(seconds * generator.fps)))
    return [reconstruct(generator.autoencoder, c.features, *c.segments[0])[:frames]
            for c in played_once(clips, one_off_of(generator))]


def whole_clip_latents(generator, clips) -> tuple:
    """``(latents (N, 3, M), seconds (N,))`` of each whole clip encoded as one period (through
    :func:`core.train.diffusion.segment_table`, with the clip's whole length as its segment)."""
    from core.segments import whole_clip
    from core.train.diffusion import segment_table

    table = segment_table([whole_clip(c) for c in clips], generator.autoencoder, generator.fps, top=1)
    return table.latent, table.cycle.numpy().astype(np.float64)


def one_off_variants(generator, clips, seconds: float, generated: list, lead_in: float = 0.3,
                     fade: float = 0.6) -> dict[str, list]:
    """Features ``(frames, D)`` of each clip in several ways of playing it (see the module's doc):
    ``{variant: [features per clip]}``.  ``generated``: the motion generated from each clip's caption."""
    from core.train.diffusion import segment_table

    frames = max(2, int(round(seconds * generator.fps)))
    table = segment_table(clips, generator.autoencoder, generator.fps, top=None)
    length = table.t_e - table.t_s
    first = [int(np.where(table.clip == i)[0][0]) for i in range(len(clips))]
    longest = [int(max(np.where(table.clip == i)[0], key=lambda r: length[r])) for i in range(len(clips))]
    cyc = table.cycle.numpy().astype(np.float64)
    out = {}
    for name, rows in (("periodic_primary", first), ("periodic_longest", longest)):
        out[name] = list(generator.decode(table.latent[rows], cyc[rows], frames).numpy())
    z, whole = whole_clip_latents(generator, clips)
    out["periodic_whole_clip"] = list(generator.decode(z, whole, frames).numpy())
    once = []
    for k, c in enumerate(clips):
        f = generator.decode(z[k:k + 1], whole[k:k + 1], min(len(c.features), frames))[0].numpy()
        once.append(np.concatenate([f, np.repeat(f[-1:], frames - len(f), 0)]))
    out["whole_clip_once_then_held"] = once
    hold, ramp = int(round(lead_in * generator.fps)), int(round(fade * generator.fps))
    led = []
    for c, g in zip(clips, generated):
        rest = np.asarray(c.features[0], np.float32)
        w = np.linspace(0.0, 1.0, ramp)[:, None]
        head = np.concatenate([np.repeat(rest[None], hold, 0), (1 - w) * rest[None] + w * g[:1]])
        led.append(np.concatenate([head, g])[:frames])
    out["generated_after_a_lead_in_from_rest"] = led
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default=None, help="dataset cache (default: the default build's)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--corpus", default=None, help="only the clips of this corpus (dataset-1, dataset-2, accad, ...)")
    ap.add_argument("--clips", type=int, default=300, help="clips drawn from the split (seeded; 0: all)")
    ap.add_argument("--evaluator", default=None, help="evaluator checkpoint (default: the shipped one)")
    ap.add_argument("--diffusion", default=None)
    ap.add_argument("--autoencoder", default=None)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--one-off", nargs="*", default=[], metavar="CONTENT",
                    help="contents done once (e.g. raise-up-right-hand): also score other ways of playing them")
    ap.add_argument("--nearest-caption", action="store_true", help="generate from each caption's nearest "
                    "training caption (core.phrasings), not from the caption as written")
    ap.add_argument("--tag", default="shipped")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "probe_stages.json"))
    args = ap.parse_args()

    from core.checkpoint import shipped
    from core.data.build import default_dataset_dir
    from core.data.captions import canonical_style
    from core.data.dataset import MotionDataset
    from core.evaluator import Evaluator
    from core.features import encode
    from core.generator import PhaseGenerator
    from core.synthesis import Segment, SynthesisOptions, generate

    t_start = time.perf_counter()
    dataset = MotionDataset(args.dataset or default_dataset_dir())
    ev = Evaluator.load(args.evaluator or shipped("evaluator"))
    gen = PhaseGenerator.shipped(diffusion=args.diffusion, autoencoder=args.autoencoder, nearest=args.nearest_caption)
    rng = np.random.default_rng(args.seed)
    corpus = {r["name"]: r.get("corpus", "") for r in dataset.records}
    clips = [c for c in dataset.clips(args.split) if c.content in ev.contents and c.segments
             and (args.corpus is None or corpus[c.name] == args.corpus)]
    if not clips:
        raise SystemExit(f"no {args.split} clip{' of ' + args.corpus if args.corpus else ''} has a content "
                         "the evaluator knows")
    if args.clips and len(clips) > args.clips:
        clips = [clips[i] for i in sorted(rng.choice(len(clips), args.clips, replace=False))]
    known = ev.known_styles
    frames = int(round(args.seconds * gen.fps))

    def label(c):
        style = canonical_style(c.style) if c.style else ""
        return c.content, style if style in known else ""

    motions = {"real": ([np.asarray(c.features[:frames]) for c in clips], list(range(len(clips))))}
    motions["segment"] = (segment_features(gen, clips, args.seconds), list(range(len(clips))))
    motions["reconstructed"] = (reconstructed_features(gen, clips, args.seconds), list(range(len(clips))))
    motions["oracle"] = oracle_features(gen, clips, args.seconds)
    captions = [c.captions[int(rng.integers(len(c.captions)))] for c in clips]
    motions["caption"] = ([encode(generate([Segment(p, args.seconds)],
                                           SynthesisOptions(fps=gen.fps, seed=args.seed + i, cleanup=False),
                                           gen).motion) for i, p in enumerate(captions)],
                          list(range(len(clips))))
    stages = {}
    for name in STAGES:
        feats, index = motions[name]
        pc, ps = ev.classify(ev.embed_features(feats))
        stages[name] = stage_scores(pc, ps, [label(clips[i]) for i in index])
    one_off = {}
    if args.one_off:
        picked = [i for i, c in enumerate(clips) if c.content in set(args.one_off)]
        if not picked:
            raise SystemExit(f"none of the {len(clips)} clips is of {', '.join(args.one_off)}")
        sub = [clips[i] for i in picked]
        variants = one_off_variants(gen, sub, args.seconds, [motions["caption"][0][i] for i in picked])
        for name, feats in {"real": [motions["real"][0][i] for i in picked], **variants}.items():
            pc, _ = ev.classify(ev.embed_features(feats))
            one_off[name] = stage_scores(pc, [""] * len(pc), [(c.content, "") for c in sub])["content"]
        print(f"one-off contents ({len(sub)} clips), content right: "
              + ", ".join(f"{k} {v['accuracy']}" for k, v in one_off.items()))
    entry = {"dataset": dataset.root, "split": args.split, "corpus": args.corpus, "clips": len(clips), "seconds": args.seconds,
             "seed": args.seed, "evaluator": args.evaluator or "shipped", "diffusion": args.diffusion or "shipped",
             "autoencoder": args.autoencoder or "shipped",
             "read_as": gen.reads_as,
             "stages": stages,
             **({"one_off": {"contents": args.one_off, "content_accuracy": one_off}} if one_off else {}),
             "run_seconds": round(time.perf_counter() - t_start, 1)}
    print(f"{len(clips)} {args.split} clips, {args.seconds:g} s each\n{'stage':<10}{'content':>10}{'style':>10}")
    for name in STAGES:
        s = stages[name]
        print(f"{name:<10}{s['content']['accuracy']!s:>10}{s['style']['accuracy']!s:>10}")
    for name in STAGES[1:]:
        print(f"{name}: most confused content {stages[name]['confused_content'][:4]}; "
              f"style {stages[name]['confused_style'][:4]}")
    write_tagged(entry, args.out, args.tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())
