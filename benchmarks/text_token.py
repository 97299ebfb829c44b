"""How well the denoiser's text token keeps what a phrasing means (issue 22).

The denoiser is conditioned on ``text_in(c)``, its own map of the sentence embedding ``c`` (one token,
``core.denoiser.Denoiser``).  A phrasing it never met is understood only as far as that token lands
among the tokens of captions that mean the same.  This fits a linear probe of content and one of style
(softmax regression) on the tokens of the training captions of a dataset cache, labelled with their
clips' labels, and scores it on the tokens of development phrasings (the evaluator's probe fit,
L2-regularised logistic regression); the same probes on the raw
sentence embeddings are the reference (what the text encoder itself keeps).  Also: how often the
nearest training caption by token (cosine) has the phrasing's labels.

    .venv/bin/python benchmarks/text_token.py --dataset UNION_CACHE [--diffusion DIR] [--tag NAME]
        [--prompts benchmarks/free_phrasing_dev2_prompts.json]

Development prompts only (the held-out set is not read here).  Writes ``benchmarks/results/text_token.json``.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time

import numpy as np
import torch
from torch import nn

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from free_phrasing import load_prompts  # noqa: E402
from reporting import write_tagged  # noqa: E402

DEV = os.path.join(ROOT, "benchmarks", "free_phrasing_dev2_prompts.json")


def caption_labels(clips) -> tuple[list[str], list[tuple[str, str]]]:
    """Every caption of ``clips`` once (sorted) and its most frequent ``(content, style)`` (the
    evaluator's probe classes, :func:`core.train.evaluator.probe_label`)."""
    from core.train.evaluator import probe_label

    seen: dict[str, collections.Counter] = {}
    for clip in clips:
        label = (probe_label(clip, "content"), probe_label(clip, "style"))
        for cap in clip.captions:
            seen.setdefault(cap, collections.Counter())[label] += 1
    texts = sorted(seen)
    return texts, [seen[t].most_common(1)[0][0] for t in texts]


def linear_probe(x: torch.Tensor, y: torch.Tensor, classes: int) -> nn.Linear:
    """The evaluator's probe fit (:func:`core.train.evaluator.fit_probe`: L2-regularised multinomial
    logistic regression) of ``x (N, d)`` → ``classes``."""
    from core.train.evaluator import fit_probe

    torch.manual_seed(0)
    probe = nn.Linear(x.shape[1], classes)
    fit_probe(probe, x, y, steps=200, l2=0.0)
    return probe.eval()


def score(train_x, labels, dev_x, dev_labels) -> dict:
    """Probe and nearest-caption accuracies of content and style on the dev phrasings."""
    out = {}
    for k, key in enumerate(("content", "style")):
        classes = sorted({lab[k] for lab in labels})
        index = {c: i for i, c in enumerate(classes)}
        y = torch.tensor([index[lab[k]] for lab in labels])
        probe = linear_probe(train_x, y, len(classes))
        with torch.no_grad():
            pred = probe(dev_x).argmax(1)
        scored = [j for j, lab in enumerate(dev_labels) if lab[k] in index and (key == "content" or lab[k])]
        out[f"{key}_probe"] = round(float(np.mean([classes[int(pred[j])] == dev_labels[j][k] for j in scored])), 4)
        out[f"{key}_scored"] = len(scored)
    tn = nn.functional.normalize(train_x, dim=1)
    near = (nn.functional.normalize(dev_x, dim=1) @ tn.T).argmax(1)
    for k, key in enumerate(("content", "style")):
        scored = [j for j, lab in enumerate(dev_labels) if key == "content" or lab[k]]
        out[f"{key}_nearest_caption"] = round(float(np.mean([labels[int(near[j])][k] == dev_labels[j][k]
                                                              for j in scored])), 4)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", required=True, help="the dataset cache the diffusion trained on")
    ap.add_argument("--diffusion", default=None, help="diffusion checkpoint (default: the shipped one)")
    ap.add_argument("--prompts", default=DEV)
    ap.add_argument("--tag", default="shipped")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "text_token.json"))
    args = ap.parse_args()
    if os.path.basename(args.prompts) == "free_phrasing_prompts.json":
        raise SystemExit("this probe is for development phrasings; the held-out set is scored by free_phrasing.py")

    from core.checkpoint import shipped
    from core.data.captions import canonical_style
    from core.data.dataset import MotionDataset
    from core.denoiser import PhaseDenoiser
    from core.text import text_encoder

    t0 = time.perf_counter()
    model = PhaseDenoiser.load(args.diffusion or shipped("diffusion"))
    net = model.sampling_net.eval()
    encoder = text_encoder(model.config.text_encoder)
    texts, labels = caption_labels(MotionDataset(args.dataset).clips("train", mirror=True))
    items = load_prompts(args.prompts)
    dev_labels = [(i["content"], canonical_style(i["style"])) for i in items]
    raw, dev_raw = encoder.encode(texts), encoder.encode([i["prompt"] for i in items])
    with torch.no_grad():
        tok, dev_tok = net.text_in(raw), net.text_in(dev_raw)
    entry = {"diffusion": args.diffusion or "shipped", "dataset": args.dataset,
             "prompts_file": os.path.relpath(args.prompts, ROOT), "prompts": len(items), "captions": len(texts),
             "sentence_embedding": score(raw, labels, dev_raw, dev_labels),
             "text_token": score(tok, labels, dev_tok, dev_labels),
             "run_seconds": round(time.perf_counter() - t0, 1)}
    print(f"{'':<22}{'content probe':>14}{'style probe':>13}{'content NN':>12}{'style NN':>10}")
    for name in ("sentence_embedding", "text_token"):
        r = entry[name]
        print(f"{name:<22}{r['content_probe']:>14}{r['style_probe']:>13}{r['content_nearest_caption']:>12}"
              f"{r['style_nearest_caption']:>10}")
    write_tagged(entry, args.out, args.tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())
