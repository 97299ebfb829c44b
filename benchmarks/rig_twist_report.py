"""How much constant twist the canonical rig leaves in each joint's local rotation.

In a well-aligned T-pose rig a joint's local rotation carries no constant
twist about its bone: the median twist over the corpus is near 0, and a left
joint's twist is the mirror (opposite sign) of its right partner's.  A
constant twist means the rig's rest frame for that bone is turned about the
bone against the body, which the child joint then undoes; mirroring flips
its sign, so mirrored data hold a second convention for the same pose.

    .venv/bin/python benchmarks/rig_twist_report.py [--dataset DIR] [--every 20]

prints the table and writes ``benchmarks/results/rig_twist.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.rotations import sixd_to_matrix  # noqa: E402


def twist_deg(R: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Twist angle (degrees, in (-180, 180]) of rotations ``R (T, 3, 3)`` about unit ``axis``."""
    q = Rotation.from_matrix(R).as_quat()  # (T, 4) x, y, z, w (scipy's order)
    along = q[:, :3] @ axis
    return (2 * np.degrees(np.arctan2(along, q[:, 3])) + 180) % 360 - 180


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--every", type=int, default=20, help="use every N-th train clip (default 20)")
    ap.add_argument("--out", default="benchmarks/results/rig_twist.json")
    args = ap.parse_args()
    ds = MotionDataset(args.dataset or default_dataset_dir())
    sk, sl = ds.skeleton, ds.layout.slices["rotations"]
    J = sk.num_joints
    per_joint: dict[str, list[float]] = {}
    for clip in ds.clips("train")[:: args.every]:
        R = sixd_to_matrix(clip.features[:, sl].reshape(-1, J, 6).astype(np.float64))  # (T, J, 3, 3)
        for j in range(1, J):
            kids = sk.children(j)
            if len(kids) != 1 or np.linalg.norm(sk.offsets[kids[0]]) < 1e-6:
                continue  # twist about a bone needs one child with a length
            axis = sk.offsets[kids[0]] / np.linalg.norm(sk.offsets[kids[0]])
            per_joint.setdefault(sk.names[j], []).append(float(np.median(twist_deg(R[:, j], axis))))
    rows = {name: {"median_deg": float(np.median(v)), "p10_deg": float(np.percentile(v, 10)),
                   "p90_deg": float(np.percentile(v, 90))} for name, v in per_joint.items()}
    print(f"{'joint':12s} {'median':>8s} {'p10':>8s} {'p90':>8s}   (twist about the bone, degrees)")
    for name, r in rows.items():
        print(f"{name:12s} {r['median_deg']:8.1f} {r['p10_deg']:8.1f} {r['p90_deg']:8.1f}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"clips_every": args.every, "joints": rows}, fh, indent=1)
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
