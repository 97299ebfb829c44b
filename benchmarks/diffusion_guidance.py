"""Choose the default classifier-free guidance scale on the val split (paper suppl. E).

For each scale ``s`` (1 = no guidance) the generator is scored on the val
split with the evaluator; the default is the scale with the best mean rank
over R-precision top-3 (higher), FID (lower), MM-Dist (lower) and the gap
between generated and real Diversity (lower), the "most balanced" choice of
the paper.  The test split is never looked at.

    .venv/bin/python benchmarks/diffusion_guidance.py [--scales 1 1.5 2.5 3.5 4.5 5.5] [--apply]

writes ``benchmarks/results/diffusion_guidance.json``; ``--apply`` stores the
chosen scale as the checkpoint's default.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.checkpoint import update_config  # noqa: E402
from core.eval import EvalConfig, Evaluation, format_table  # noqa: E402
from core.evaluator import Evaluator  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reporting import write_results  # noqa: E402


def mean(row: dict, key: str) -> float:
    """The mean over rounds of metric ``key`` of an evaluation result."""
    return float(row["metrics"][key]["mean"])


def pick(rows: list[dict], real: dict) -> int:
    """Index of the row with the best mean rank over the four criteria."""
    crit = [[-mean(r, "r_precision_top3") for r in rows], [mean(r, "fid") for r in rows],
            [mean(r, "mm_dist") for r in rows], [abs(mean(r, "diversity") - mean(real, "diversity")) for r in rows]]
    ranks = np.mean([np.argsort(np.argsort(c)) for c in crit], axis=0)
    return int(np.argmin(ranks))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--diffusion", default=shipped("diffusion"))
    ap.add_argument("--autoencoder", default=shipped("autoencoder"))
    ap.add_argument("--evaluator", default=shipped("evaluator"))
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.5, 2.5, 3.5, 4.5, 5.5])
    ap.add_argument("--replications", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mm-prompts", type=int, default=20, help="prompts for MultiModality (0: skip it)")
    ap.add_argument("--apply", action="store_true", help="store the chosen scale in the checkpoint")
    ap.add_argument("--out", default="benchmarks/results/diffusion_guidance.json")
    args = ap.parse_args()

    dataset = MotionDataset(args.dataset or default_dataset_dir())
    evaluator = Evaluator.load(args.evaluator)
    config = EvalConfig(split="val", replications=args.replications, seed=args.seed, mm_prompts=args.mm_prompts)
    real = Evaluation(evaluator, dataset, dataclasses.replace(config, mm_prompts=0))
    for _ in real.run():
        pass
    rows = []
    for s in args.scales:
        gen = PhaseGenerator.shipped(args.diffusion, args.autoencoder, guidance=s)
        run = Evaluation(evaluator, dataset, config, gen, f"s={s:g}")
        for _ in run.run():
            pass
        rows.append({**run.result, "guidance": s})
        print(format_table([real.result] + rows))
    best = pick(rows, real.result)
    chosen = args.scales[best]
    print(f"chosen guidance scale (val split, mean rank of R@3, FID, MM-Dist, Diversity gap): {chosen:g}")
    report = {"split": "val", "replications": args.replications, "rule": "best mean rank of R@3 (up), FID, "
              "MM-Dist and |Diversity - real| (down)", "chosen": chosen, "real": real.result, "rows": rows}
    write_results(report, args.out)
    if args.apply:
        update_config(args.diffusion, "diffusion", {
            "config.guidance": float(chosen),
            "guidance_selection": {"split": "val", "rule": report["rule"], "scales": args.scales,
                                   "result_file": args.out}})
        print(f"{args.diffusion}: default guidance {chosen:g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
