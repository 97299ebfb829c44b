"""Does the evaluator understand phrasings that no training caption uses?

For each hand-written prompt (none of them is a caption of the dataset),
the evaluator's text embedding is matched to the nearest (content, style)
centroid of the test split's real-motion embeddings; we count how often the
content (and, where the prompt names one, the style) is right.  The same
is done with one real caption per label as the reference.

    .venv/bin/python benchmarks/eval_text_generalization.py [--evaluator DIR] [--dataset DIR]

writes ``benchmarks/results/eval_text_generalization.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.evaluator import Evaluator  # noqa: E402

# (prompt, content, style or None)
NOVEL = [
    ("someone strolls ahead", "walk", None),
    ("a guy goes for a walk", "walk", None),
    ("a person jogs", "run", None),
    ("a tired person jogs", "run", "exhausted"),
    ("a young person runs", "run", "youthful"),
    ("an old man walks and turns left", "walk-turn-left", "elderly"),
    ("a woman takes a left turn while walking", "walk-turn-left", "feminine"),
    ("someone veers to the right as they walk", "walk-turn-right", None),
    ("a kid lifts both arms", "raise-up-both-hands", "youthful"),
    ("someone puts up their right hand to ask a question", "raise-up-right-hand", None),
    ("a person raises the left arm", "raise-up-left-hand", None),
    ("a woman waves goodbye with her right hand", "wave-right-hand", "feminine"),
    ("someone waves with both arms over the head", "wave-both-hands", None),
    ("an energetic person waves the left hand", "wave-left-hand", "active"),
    ("a macho man walks", "walk", "masculine"),
    ("an exhausted man drags himself forward", "walk", "exhausted"),
    ("a grandmother waves hello with both hands", "wave-both-hands", "elderly"),
    ("a lively person sprints", "run", "active"),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--evaluator", default=shipped("evaluator"))
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--out", default="benchmarks/results/eval_text_generalization.json")
    args = ap.parse_args()
    ev = Evaluator.load(args.evaluator)
    ds = MotionDataset(args.dataset or default_dataset_dir())
    clips = ds.clips("test", mirror=True)
    all_captions = {cap for c in ds.clips(mirror=True) for cap in c.captions}
    emb = ev.embed_features([c.features[:196] for c in clips])
    labels = sorted({(c.content, c.style) for c in clips})
    centroids = np.stack([emb[[i for i, c in enumerate(clips) if (c.content, c.style) == lab]].mean(0)
                          for lab in labels])
    centroids /= np.linalg.norm(centroids, axis=1, keepdims=True)

    def score(items):
        rows = []
        text = ev.embed_prompts([p for p, _, _ in items])
        for (prompt, content, style), t in zip(items, text):
            d = np.linalg.norm(centroids - t, axis=1)
            best = labels[int(np.argmin(d))]
            content_rank = 1 + int(np.sum(d < min(d[i] for i, lab in enumerate(labels) if lab[0] == content)))
            rows.append({"prompt": prompt, "content": content, "style": style, "nearest": list(best),
                         "content_ok": best[0] == content, "style_ok": None if style is None else best[1] == style,
                         "content_rank": content_rank})
        with_style = [r for r in rows if r["style"] is not None]
        return rows, {"content_accuracy": float(np.mean([r["content_ok"] for r in rows])),
                      "style_accuracy": float(np.mean([r["style_ok"] for r in with_style])) if with_style else None,
                      "prompts": len(rows)}

    unseen = [x for x in NOVEL if x[0] not in all_captions]
    assert len(unseen) == len(NOVEL), "a 'novel' prompt is a dataset caption"
    novel_rows, novel_summary = score(NOVEL)
    reference = []
    for content, style in labels:
        cap = next(c.captions[0] for c in clips if (c.content, c.style) == (content, style))
        reference.append((cap, content, style))
    _, ref_summary = score(reference)
    print(f"{'prompt':55s} {'nearest label':40s} content style")
    for r in novel_rows:
        print(f"{r['prompt']:55s} {'|'.join(r['nearest']):40s} {'ok' if r['content_ok'] else '--':7s} "
              f"{'' if r['style_ok'] is None else ('ok' if r['style_ok'] else '--')}")
    print(f"novel phrasings: content {novel_summary['content_accuracy']:.3f}, style {novel_summary['style_accuracy']:.3f} "
          f"({len(NOVEL)} prompts); dataset captions: content {ref_summary['content_accuracy']:.3f}, "
          f"style {ref_summary['style_accuracy']:.3f} ({len(reference)} labels; chance 1/{len(labels)} per label)")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"novel": novel_summary, "dataset_captions": ref_summary, "rows": novel_rows,
                   "labels": len(labels)}, fh, indent=1)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
