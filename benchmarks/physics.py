"""Does the motion stand on the floor? Per content: real clips, reconstructions, generated motion.

For every content of the test split, the physical measures of :func:`core.metrics.physics` —
foot contact ratio, foot height during contact and during slow (stance) frames, the lowest foot
height, skate (horizontal foot speed during contact), jerk, root drift and ground penetration — for

* **real**: the test clips (the representation's round trip at 20 fps);
* **recon**: the autoencoder's reconstruction of each (E then D);
* **gen @ F**: generated motion from the same clips' captions, ``--seeds`` seeds each, ``--seconds``
  long, at each output rate ``F`` (20: the model's own, 30 and 60 by phase interpolation), with the
  synthesizer's default settings (``--raw`` adds rows with the clean-up switched off, where the
  option exists).

The contact rule (a height and a speed, each foot joint's resting height calibrated on the train
split's real clips: :mod:`core.contacts`) is the same for all rows, and the one the shipped
autoencoder carries, which the clean-up plants feet by.  Each generated or reconstructed cell is
printed beside the real median and flagged ``!`` when it lies outside the real clips' p5-p95 of
that content, with two exceptions where less is never worse: skate and penetration are flagged only
above the p95 (a foot that does not slide at all is planted, not wrong), and the drift of in-place
contents (real median under 0.1 m/s) only above twice the real median (the issue's target).

The ``targets`` entry checks the issue's targets on the default generated rows: for every content
with at least 20 test clips, skate, contact height, contact ratio and jerk as flagged above; for
in-place contents, drift at most twice the real median.

    .venv/bin/python benchmarks/physics.py [--seeds 2] [--captions 6] [--fps 20 30 60] [--raw]

writes ``benchmarks/results/physics.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core import contacts, metrics  # noqa: E402
from core.autoencoder import reconstruct  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.features import decode  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.synthesis import Segment, Synthesis, SynthesisOptions  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reporting import write_results  # noqa: E402

#: The measures in the table, their units and how many decimals to print.
COLUMNS = [("contact_ratio", "contact", 2), ("contact_height_cm", "h@contact cm", 1),
           ("stance_height_cm", "h@stance cm", 1), ("lowest_cm", "lowest cm", 1), ("skate_m_s", "skate m/s", 3),
           ("jerk", "jerk m/s3", 1), ("drift_m_s", "drift m/s", 3), ("penetration_cm", "penetr. cm", 2)]


def summarise(values: list[dict]) -> dict:
    """Median, p5 and p95 of every measure over motions (NaNs, e.g. no contact at all, left out)."""
    out = {}
    for key, _, _ in COLUMNS:
        v = np.array([m[key] for m in values], np.float64)
        ok = v[np.isfinite(v)]
        out[key] = {"median": float(np.median(ok)) if len(ok) else float("nan"),
                    "p5": float(np.percentile(ok, 5)) if len(ok) else float("nan"),
                    "p95": float(np.percentile(ok, 95)) if len(ok) else float("nan"),
                    "defined": int(len(ok)), "n": int(len(v))}
    return out


def span(cell: dict, decimals: int) -> str:
    """``"p5-p95"`` of a real cell."""
    return f"{cell['p5']:.{decimals}f}-{cell['p95']:.{decimals}f}" if np.isfinite(cell["p5"]) else "-"


#: Measures where being under the real p5 is no fault (0 is ideal): only the p95 side is flagged.
UPPER_ONLY = ("skate_m_s", "penetration_cm")
#: A content whose real clips' median drift is below this stays in place (m/s).
IN_PLACE_DRIFT = 0.1
#: The issue's target measures, for contents with at least TARGET_CLIPS real test clips.
TARGETS = ("skate_m_s", "contact_height_cm", "contact_ratio", "jerk")
TARGET_CLIPS = 20


def flag(cell: dict, real: dict, key: str = "") -> bool:
    """Is this cell's median outside the real p5-p95 (or undefined where real motion has it)?

    For ``key`` in :data:`UPPER_ONLY` only the p95 side counts; the drift of an in-place content
    (real median under :data:`IN_PLACE_DRIFT`) is flagged above twice the real median.
    """
    m, lo, hi = cell["median"], real["p5"], real["p95"]
    if not np.isfinite(lo):
        return False
    if not np.isfinite(m):
        return True
    if key in UPPER_ONLY:
        return m > hi + 1e-9
    if key == "drift_m_s" and real["median"] < IN_PLACE_DRIFT:
        return m > 2 * real["median"] + 1e-9
    return m < lo - 1e-9 or m > hi + 1e-9


def targets(report: dict) -> dict:
    """The issue's targets on the default generated rows (``gen@F``): per content, the failed checks."""
    out = {}
    for content, entry in report["contents"].items():
        real = entry["rows"]["real"]
        keys = list(TARGETS) if entry["real_clips"] >= TARGET_CLIPS else []
        if real["drift_m_s"]["median"] < IN_PLACE_DRIFT:
            keys.append("drift_m_s")
        failed = sorted(f"{label}:{key}" for label, cells in entry["rows"].items()
                        if label.startswith("gen@") and " " not in label
                        for key in keys if flag(cells[key], real[key], key))
        out[content] = {"checked": keys, "failed": failed}
    return out


def contact_rule(autoencoder, ds: MotionDataset) -> tuple[contacts.ContactRule, str]:
    """The contact rule every row is measured by, and where it came from: the autoencoder's own
    calibration, or (a checkpoint without one) a calibration on ``ds``'s train clips, the same way."""
    if autoencoder.contact_rule is not None:
        return autoencoder.contact_rule, "the shipped autoencoder's calibration"
    train = ds.clips("train", mirror=False)
    rule = contacts.calibrate([(ds.motion(c).positions(), ds.fps) for c in train], ds.layout.contact_joints)
    return rule, f"calibrated on {len(train)} train clips"


def distinct_captions(clips: list, n: int) -> list[str]:
    """The first caption of each clip, without repeats, the first ``n`` of them."""
    captions = []
    for c in clips:
        if c.captions[0] not in captions:
            captions.append(c.captions[0])
    return captions[:n]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--diffusion", default=None, help="diffusion checkpoint folder (default: the shipped one)")
    ap.add_argument("--autoencoder", default=None, help="autoencoder checkpoint folder (default: the shipped one)")
    ap.add_argument("--seeds", type=int, default=2, help="generated motions per caption")
    ap.add_argument("--captions", type=int, default=6, help="test captions per content (distinct clips)")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--fps", type=float, nargs="+", default=[20.0, 30.0, 60.0])
    ap.add_argument("--min-clips", type=int, default=5, help="contents with fewer real test clips are skipped")
    ap.add_argument("--raw", action="store_true", help="also generate with the clean-up switched off")
    ap.add_argument("--no-band-limit", dest="band_limit", action="store_false",
                    help="play the latents with the phases above the decoder's Nyquist rate (the old default)")
    ap.add_argument("--out", default="benchmarks/results/physics.json")
    args = ap.parse_args()
    t0 = time.perf_counter()
    ds = MotionDataset(args.dataset or default_dataset_dir())
    gen = PhaseGenerator.shipped(args.diffusion, args.autoencoder, band_limit=args.band_limit)
    joints = ds.layout.contact_joints
    rule, source = contact_rule(gen.autoencoder, ds)
    print(f"contact rule ({source}): rest heights (cm) " + ", ".join(f"{ds.skeleton.names[j]} {100 * r:.1f}"
                                                         for j, r in zip(joints, rule.rest))
          + f"; within {100 * rule.height:.0f} cm of rest and under {rule.speed} m/s")
    test = ds.clips("test", mirror=False)
    contents = sorted({c.content for c in test})
    has_cleanup = "cleanup" in {f.name for f in dataclasses.fields(SynthesisOptions)}
    variants = [("default", {})] + ([("raw", {"cleanup": False})] if args.raw and has_cleanup else [])
    report = {"rule": dataclasses.asdict(rule), "rule_source": source, "joints": [ds.skeleton.names[j] for j in joints],
              "seeds": args.seeds, "captions": args.captions, "seconds": args.seconds, "fps": args.fps,
              "cleanup_option": has_cleanup, "band_limit": args.band_limit, "contents": {}}
    header = f"{'content':<20}{'clips':>6} {'row':<12}" + "".join(f"{name:>14}" for _, name, _ in COLUMNS)
    print(header)
    for content in contents:
        clips = [c for c in test if c.content == content]
        if len(clips) < args.min_clips:
            continue
        rows = {}
        real = [metrics.physics(ds.motion(c).positions(), ds.fps, joints, rule) for c in clips]
        rows["real"] = summarise(real)
        recon = []
        for c in clips:
            t_s, t_e = c.segments[0]
            f = reconstruct(gen.autoencoder, c.features, t_s, t_e)
            recon.append(metrics.physics(decode(f, ds.skeleton, ds.fps).positions(), ds.fps, joints, rule))
        rows["recon"] = summarise(recon)
        captions = distinct_captions(clips, args.captions)
        for fps in args.fps:
            for name, extra in variants:
                values = []
                for i, caption in enumerate(captions):
                    for seed in range(args.seeds):
                        run = Synthesis(gen, [Segment(caption, args.seconds)],
                                        SynthesisOptions(fps=fps, seed=seed, **extra))
                        for _ in run.run():
                            pass
                        m = run.result.motion
                        values.append(metrics.physics(m.positions(), m.fps, joints, rule))
                label = f"gen@{fps:g}" + ("" if name == "default" else f" {name}")
                rows[label] = summarise(values)
        report["contents"][content] = {"real_clips": len(clips), "captions": captions, "rows": rows}
        for label, cells in rows.items():
            line = f"{content if label == 'real' else '':<20}{len(clips) if label == 'real' else '':>6} {label:<12}"
            for key, _, dec in COLUMNS:
                cell = cells[key]
                text = f"{cell['median']:.{dec}f}" if np.isfinite(cell["median"]) else "-"
                if label != "real":
                    text += "!" if flag(cell, rows["real"][key], key) else " "
                else:
                    text += " "
                line += f"{text:>14}"
            print(line)
        spans = [span(rows["real"][key], dec) for key, _, dec in COLUMNS]
        print(f"{'':<26} {'real p5-p95':<12}" + "".join(f"{text:>14}" for text in spans))
    flagged = {content: sorted({f"{label}:{key}" for label, cells in entry["rows"].items() if label != "real"
                                for key, _, _ in COLUMNS if flag(cells[key], entry["rows"]["real"][key], key)})
               for content, entry in report["contents"].items()}
    report["flagged"] = flagged
    report["targets"] = targets(report)
    met = [c for c, t in report["targets"].items() if t["checked"] and not t["failed"]]
    print(f"targets met by {len(met)} of {sum(1 for t in report['targets'].values() if t['checked'])} contents")
    for content, t in report["targets"].items():
        if t["failed"]:
            print(f"  {content}: " + ", ".join(t["failed"]))
    report["seconds_taken"] = round(time.perf_counter() - t0, 1)
    write_results(report, args.out)
    return 0


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(main())
