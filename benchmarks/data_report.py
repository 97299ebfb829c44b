"""Figures of the data foundation -> benchmarks/results/data.json (+ segments.png).

    .venv/bin/python -m core data build            # once, a few minutes
    .venv/bin/python benchmarks/data_report.py     # this report, about a minute

* FK round trip: test-split clips, features -> decode -> FK positions vs the
  canonical motion's FK positions (mm).
* Rig conversion: the original BVH's FK (metres) vs our T-pose rig's FK at
  the source rate (mm; the symmetrised offsets are all that differs).
* BVH round trip: our writer -> our reader, channel values and positions.
* The dataset summary and build time, read from the cache.
* Primary segments (Eq. 1) of a walk, a wave and a bow drawn on their frame
  distance matrices.
* Clips and minutes per source (corpus) and per action, per split, with each
  source's file and sha256 -> benchmarks/results/data_report.json (``--summary-only``: this alone,
  a second; any cache, e.g. one of several sources:
  ``python benchmarks/data_report.py --cache ~/.cache/diffusionphase/bandai-extra-20fps --summary-only``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from core.bvh import format_bvh, parse_bvh  # noqa: E402
from core.data.build import default_dataset_dir, format_summary, summarize  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.data.sources import default_archive, iter_archive_bvh  # noqa: E402
from core.features import round_trip  # noqa: E402
from core.motion import Motion  # noqa: E402
from core.segments import SegmentConfig, distance_matrix, pose_descriptors, primary_segments  # noqa: E402
from core.skeleton import forward_kinematics  # noqa: E402

FIGURE_CLIPS = ("dataset-2_walk_normal_001", "dataset-2_wave-both-hands_normal_001", "dataset-1_bow_normal_001")


def stats(values: list[float]) -> dict:
    a = np.asarray(values)
    return {"mean": float(a.mean()), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def segment_figure(ds: MotionDataset, path: str) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = SegmentConfig(**ds.meta["config"]["segments"])
    by_name = {c.name: c for c in ds.clips()}
    fig, axes = plt.subplots(1, len(FIGURE_CLIPS), figsize=(5 * len(FIGURE_CLIPS), 5.2))
    chosen = {}
    for ax, name in zip(axes, FIGURE_CLIPS):
        clip = by_name[name]
        d = pose_descriptors(clip.features, ds.layout, ds.fps, cfg)
        D = distance_matrix(d)
        segs = primary_segments(d, ds.fps, cfg)
        chosen[name] = [[a, b] for a, b, _ in segs]
        T = len(d)
        ax.imshow(D, cmap="viridis", origin="upper", extent=(0, T / ds.fps, T / ds.fps, 0))
        for k, (a, b, _) in enumerate(segs):
            style = dict(color="red" if k == 0 else "white", lw=2 if k == 0 else 1)
            ax.plot([a / ds.fps], [b / ds.fps], "o", ms=9 if k == 0 else 5, mfc="none", mew=2, **style)
            ax.plot([b / ds.fps], [a / ds.fps], "o", ms=9 if k == 0 else 5, mfc="none", mew=2, **style)
        a, b, _ = segs[0]
        ax.axvline(a / ds.fps, color="red", ls="--", lw=1)
        ax.axvline(b / ds.fps, color="red", ls="--", lw=1)
        ax.set_title(f"{name}\nbest t_s={a / ds.fps:.2f}s t_e={b / ds.fps:.2f}s (red), top-{len(segs)} (white)",
                     fontsize=9)
        ax.set_xlabel("frame j (s)")
        ax.set_ylabel("frame i (s)")
    fig.suptitle("|d_i - d_j| of pose features, primary segments by Eq. 1 "
                 f"(l1={cfg.lambda1}, l2={cfg.lambda2}, l3={cfg.lambda3}, l4={cfg.lambda4})")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return chosen


def source_report(ds: MotionDataset, cache: str) -> dict:
    """Clips and minutes per source (corpus) and per action, overall and per split."""
    records = ds.records
    summary = summarize(records, ds.fps)
    per_split = {split: summarize([r for r in records if r["split"] == split], ds.fps)
                 for split in sorted({r["split"] for r in records})}
    return {
        "cache": cache,
        "sources": ds.meta.get("sources") or [{"path": ds.meta["source"], "sha256": ds.meta["source_sha256"]}],
        "licences": ds.meta.get("licences") or [ds.meta.get("licence")],
        "fps": ds.fps,
        "build_seconds": ds.meta["summary"].get("build_seconds"),
        "skipped": ds.meta["skipped"],
        "clips": summary["clips"], "minutes": summary["minutes"],
        "per_source": summary["corpus"],
        "per_action": summary["action"],
        "per_split": {split: {"clips": v["clips"], "minutes": v["minutes"], "per_source": v["corpus"]}
                      for split, v in per_split.items()},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cache", default=default_dataset_dir())
    parser.add_argument("--archive", default=default_archive())
    parser.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "data.json"))
    parser.add_argument("--sources-out", default=os.path.join(ROOT, "benchmarks", "results", "data_report.json"))
    parser.add_argument("--summary-only", action="store_true",
                        help="only the figures per source and action (data_report.json)")
    args = parser.parse_args()

    ds = MotionDataset(args.cache)
    report = source_report(ds, args.cache)
    os.makedirs(os.path.dirname(args.sources_out), exist_ok=True)
    with open(args.sources_out, "w") as fh:
        json.dump(report, fh, indent=1)
    print(f"{'source':<16}{'clips':>8}{'minutes':>10}")
    for name, v in report["per_source"].items():
        print(f"{name:<16}{v['clips']:>8}{v['minutes']:>10.1f}")
    print(f"{'action':<24}{'clips':>8}{'minutes':>10}  corpora")
    for name, v in report["per_action"].items():
        print(f"{name:<24}{v['clips']:>8}{v['minutes']:>10.1f}  {','.join(v['corpora'])}")
    print(f"wrote {args.sources_out}")
    if args.summary_only:
        return 0
    # The round trips below read the Bandai clips of the test split back from the corpus archive.
    test = {r["name"]: r for r in ds.records if r["split"] == "test" and r["corpus"].startswith("dataset-")}
    fk_mean, fk_max, rig_err, bvh_val, bvh_pos = [], [], [], [], []
    t0 = time.time()
    for name, member, text in iter_archive_bvh(args.archive, set(test)):
        bvh = parse_bvh(text, member)
        motion = Motion.from_bvh(bvh)
        # Rig conversion at the source rate.
        sk, R, root = bvh.to_arrays()
        P_src, _ = forward_kinematics(sk.scaled(0.01), R, root * 0.01)
        rig_err.append(float(np.linalg.norm(P_src - motion.positions(), axis=-1).max() * 1000))
        # Features round trip at the dataset rate.
        _, e = round_trip(motion.resampled(ds.fps))
        fk_mean.append(float(e.mean()))
        fk_max.append(float(e.max()))
        # BVH round trip through our writer and reader.
        ours = motion.to_bvh(unit="cm")
        again = parse_bvh(format_bvh(ours), "roundtrip")
        bvh_val.append(float(np.abs(again.values - ours.values).max()))
        P_again = Motion.from_bvh(again, unit="cm").positions()
        bvh_pos.append(float(np.linalg.norm(P_again - motion.positions(), axis=-1).max() * 1000))
    seconds = time.time() - t0
    chosen = segment_figure(ds, os.path.join(os.path.dirname(args.out), "segments.png"))
    summary = ds.meta["summary"]
    result = {
        "dataset": {"cache": args.cache, "source": ds.meta["source"], "source_sha256": ds.meta["source_sha256"],
                    "fps": ds.fps, "feature_dim": ds.layout.dim, "joints": ds.skeleton.num_joints,
                    "skipped": len(ds.meta["skipped"])},
        "summary": summary,
        "build_seconds": summary["build_seconds"],
        "test_clips": len(fk_mean),
        "fk_round_trip_mm": {"per_clip_mean": stats(fk_mean), "per_clip_max": stats(fk_max)},
        "rig_conversion_mm": stats(rig_err),
        "bvh_round_trip": {"channel_abs_max": stats(bvh_val), "position_mm": stats(bvh_pos)},
        "primary_segments_frames": chosen,
        "report_seconds": round(seconds, 1),
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(result, fh, indent=1)
    print(format_summary(summary))
    print(f"\ntest clips: {len(fk_mean)}")
    print(f"FK round trip (features -> positions), mm: mean {np.mean(fk_mean):.2e}, max {np.max(fk_max):.2e}")
    print(f"rig conversion (BVH FK vs T-pose rig FK), mm: mean {np.mean(rig_err):.3f}, max {np.max(rig_err):.3f}")
    print(f"BVH round trip: channel max |diff| {np.max(bvh_val):.2e}, positions max {np.max(bvh_pos):.2e} mm")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
