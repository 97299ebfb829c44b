"""Free phrasing: are styles and actions understood in the words people use?

The held-out prompts of ``benchmarks/free_phrasing_prompts.json`` (written before anything was tuned;
no training or caption code reads the file) are scored two ways with the evaluator's content and
style probe:

* **text side**: the probe on the evaluator's embedding of the prompt itself;
* **motion side**: the probe on motions the generator makes from the prompt (``--seeds`` samples of
  ``--seconds`` each, at the models' 20 fps, clean-up off: what the diffusion made), one vote per
  sample.

A prompt is scored for content where the evaluator knows its content, and for style where it names
a style the evaluator knows (prompts of actions or styles the evaluator has no class for are counted
apart, as not scorable).  Per style and per content the accuracies are listed too.  Each run is kept
under its ``--tag`` in the results file (``before`` and ``after`` a change, for instance).

    .venv/bin/python benchmarks/free_phrasing.py --tag before [--seeds 2] [--diffusion DIR --autoencoder DIR]
        [--nearest-caption | --label-caption] [--prompts benchmarks/free_phrasing_dev2_prompts.json]

The generator reads each prompt as typed, as the product does by default; ``--nearest-caption``
reads it as the nearest caption its diffusion trained on (:mod:`core.phrasings`; the caption is kept in
each row, ``understood``).  ``--label-caption`` is a ceiling, not a reading: each prompt is replaced by a
caption the caption rules make for its own labels (``captions_for(content, style)``, seeded by the
prompt's place in the file), so the motion side is what a perfect reading of the prompt's labels would
give; the text side stays the prompt's own.  Two development sets, none of whose prompts is in the
held-out file, are for choosing without choosing on the held-out set:
``benchmarks/free_phrasing_dev_prompts.json`` (60 prompts) and ``benchmarks/free_phrasing_dev2_prompts.json``
(239, written by a helper that never opened the held-out file, every style at least 8 times).

writes ``benchmarks/results/free_phrasing.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from reporting import write_tagged  # noqa: E402

PROMPTS = os.path.join(ROOT, "benchmarks", "free_phrasing_prompts.json")


def load_prompts(path: str) -> list[dict]:
    """The held-out prompts: a list of ``{"prompt", "content", "style"}`` (style "" where none)."""
    with open(path) as fh:
        items = json.load(fh)
    if not isinstance(items, list) or not all(isinstance(i, dict) and i.get("prompt") for i in items):
        raise SystemExit(f"{path}: expected a list of {{'prompt', 'content', 'style'}} objects")
    return [{"prompt": i["prompt"], "content": i.get("content") or "", "style": i.get("style") or ""} for i in items]


def label_caption(item: dict, index: int) -> str:
    """A caption the caption rules make for ``item``'s own content and style (its prompt where they make
    none for that content)."""
    from core.data.captions import captions_for
    from core.errors import CaptionError

    try:
        return captions_for(item["content"], item["style"] or "normal", n=1, seed=index)[0]
    except CaptionError:
        return item["prompt"]


def accuracy(rows: list[dict], key: str, side: str) -> dict:
    """``{"right", "scored", "accuracy"}`` of ``side``'s ``key`` predictions over scorable rows."""
    scored = [r for r in rows if r[f"{key}_scorable"]]
    right = sum(r[side][f"{key}_right"] for r in scored)
    n = sum(r[side]["votes"] for r in scored)
    return {"right": right, "scored": n, "accuracy": round(right / n, 4) if n else None}


def summarize(rows: list[dict]) -> dict:
    out = {}
    for side in ("text", "motion"):
        block = {"content": accuracy(rows, "content", side), "style": accuracy(rows, "style", side)}
        for key in ("style", "content"):
            per = defaultdict(list)
            for r in rows:
                if r[f"{key}_scorable"]:
                    per[r[key]].append(r)
            block[f"per_{key}"] = {k: accuracy(v, key, side) for k, v in sorted(per.items())}
        out[side] = block
    out["not_scorable"] = {
        "content": sorted({r["content"] for r in rows if not r["content_scorable"]}),
        "style": sorted({r["style"] for r in rows if r["style"] and not r["style_scorable"]})}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--prompts", default=PROMPTS)
    ap.add_argument("--evaluator", default=None, help="evaluator checkpoint (default: the shipped one)")
    ap.add_argument("--diffusion", default=None)
    ap.add_argument("--autoencoder", default=None)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--nearest-caption", action="store_true", help="read each prompt as the nearest "
                    "training caption (core.phrasings), not as written")
    ap.add_argument("--label-caption", action="store_true", help="generate from a caption of each prompt's own "
                    "labels instead of the prompt (the motion side a perfect reading would give)")
    ap.add_argument("--tag", default="before")
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "free_phrasing.json"))
    args = ap.parse_args()
    if args.nearest_caption and args.label_caption:
        ap.error("--nearest-caption and --label-caption are two different readings; give one")

    from core.checkpoint import shipped
    from core.data.captions import canonical_style
    from core.evaluator import Evaluator
    from core.features import encode
    from core.generator import PhaseGenerator
    from core.synthesis import Segment, SynthesisOptions, generate

    t_start = time.perf_counter()
    items = load_prompts(args.prompts)
    ev = Evaluator.load(args.evaluator or shipped("evaluator"))
    gen = PhaseGenerator.shipped(diffusion=args.diffusion, autoencoder=args.autoencoder, nearest=args.nearest_caption)
    # A style two corpora name differently ("old" / "elderly", "masculinity" / "masculine") shares
    # its phrasings, so no text can tell the two apart: they are scored as one style.
    for item in items:
        item["style"] = canonical_style(item["style"]) if item["style"] else ""
    contents, styles = set(ev.contents), ev.known_styles
    text_c, text_s = ev.classify(ev.embed_prompts([i["prompt"] for i in items]))
    understood = gen.understood([i["prompt"] for i in items])
    played = [i["prompt"] for i in items]
    if args.label_caption:
        played = understood = [label_caption(item, k) for k, item in enumerate(items)]
    rows = []
    for k, item in enumerate(items):
        feats = [encode(generate([Segment(played[k], args.seconds)],
                                 SynthesisOptions(fps=gen.fps, seed=seed, cleanup=False), gen).motion)
                 for seed in range(args.seeds)]
        mc, ms = ev.classify(ev.embed_features(feats))
        row = {**item, "understood": understood[k], "content_scorable": item["content"] in contents,
               "style_scorable": bool(item["style"]) and item["style"] in styles,
               "text": {"content": text_c[k], "style": text_s[k], "votes": 1,
                        "content_right": int(text_c[k] == item["content"]),
                        "style_right": int(text_s[k] == item["style"])},
               "motion": {"content": mc, "style": ms, "votes": len(mc),
                          "content_right": sum(c == item["content"] for c in mc),
                          "style_right": sum(s == item["style"] for s in ms)}}
        rows.append(row)
        if (k + 1) % 25 == 0:
            print(f"{k + 1}/{len(items)} prompts in {time.perf_counter() - t_start:.0f} s")
    summary = summarize(rows)
    entry = {"prompts": len(items), "seeds": args.seeds, "seconds": args.seconds,
             "evaluator": args.evaluator or "shipped", "diffusion": args.diffusion or "shipped",
             "autoencoder": args.autoencoder or "shipped", "prompts_file": os.path.relpath(args.prompts, ROOT),
             "read_as": "a caption of its labels" if args.label_caption else gen.reads_as,
             "summary": summary, "rows": rows, "run_seconds": round(time.perf_counter() - t_start, 1)}
    print(f"\n{'':<12}{'content':>10}{'style':>10}")
    for side in ("text", "motion"):
        c, s = summary[side]["content"], summary[side]["style"]
        print(f"{side:<12}{c['accuracy'] if c['accuracy'] is not None else '-':>10}"
              f"{s['accuracy'] if s['accuracy'] is not None else '-':>10}   ({c['scored']} / {s['scored']} scored)")
    print("\nstyle accuracy per style (text / motion):")
    for style, t in summary["text"]["per_style"].items():
        m = summary["motion"]["per_style"][style]
        print(f"  {style:<16}{t['accuracy']!s:>8} {m['accuracy']!s:>8}   ({t['scored']} prompts)")
    if summary["not_scorable"]["content"] or summary["not_scorable"]["style"]:
        print(f"not scorable by this evaluator: {summary['not_scorable']}")
    write_tagged(entry, args.out, args.tag)
    return 0


if __name__ == "__main__":
    sys.exit(main())
