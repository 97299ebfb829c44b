"""Heading drift: how much does one period turn, against how much it should?

Phase repetition plays a period again and again, so any turn the decoder
puts into one period adds up: 5° per 6-second walk cycle is a full circle
in 7 minutes.  Per content of the test split this reports

* **real**: the net turn over each clip's best primary segment (one period),
  median of the absolute value, and its median signed value;
* **reconstruction**: E then D of that segment repeated three times, the net
  turn of the middle period minus the real one (median absolute error and
  mean signed error), and the same for the root travel per period;
* **generated**: the shipped diffusion on up to 8 of the content's test
  captions, ``--seeds`` samples each at the predicted cycle; the net turn of
  one period (median absolute, mean signed) and the root speed.

    .venv/bin/python benchmarks/heading_drift.py [--seeds 4]

writes ``benchmarks/results/heading_drift.json``.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from core.autoencoder import PhaseAutoencoder, decode_periods  # noqa: E402
from core.checkpoint import shipped  # noqa: E402
from core.data.build import default_dataset_dir  # noqa: E402
from core.data.dataset import MotionDataset  # noqa: E402
from core.generator import PhaseGenerator  # noqa: E402
from core.train.losses import period_travel  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from reporting import write_results  # noqa: E402


def travel(features: np.ndarray, layout) -> np.ndarray:
    """``(3,)`` net turn (degrees) and root travel (metres, x and z) over all of ``features (T, D)``."""
    f = torch.from_numpy(np.array(features, np.float64))[None]
    out = period_travel(f, torch.tensor([len(features)]), layout)[0].numpy()
    return np.array([np.degrees(out[0]), out[1], out[2]])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--autoencoder", default=shipped("autoencoder"))
    ap.add_argument("--diffusion", default=shipped("diffusion"))
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--captions", type=int, default=8)
    ap.add_argument("--out", default="benchmarks/results/heading_drift.json")
    args = ap.parse_args()
    ds = MotionDataset(args.dataset or default_dataset_dir())
    ae = PhaseAutoencoder.load(args.autoencoder)
    gen = PhaseGenerator.shipped(args.diffusion, args.autoencoder)
    lay = ds.layout
    by = collections.defaultdict(list)
    for c in ds.clips("test"):
        if c.segments and c.segments[0][1] - c.segments[0][0] >= 12:
            by[c.content].append(c)
    report = {"autoencoder_sha256": ae.meta["weights_sha256"], "diffusion": args.diffusion, "contents": {}}
    print(f"{'content':<22}{'n':>4}{'real |turn|':>12}{'rec err':>9}{'rec bias':>9}{'rec travel':>11}"
          f"{'gen |turn|':>11}{'gen bias':>9}{'gen m/s':>8}{'real m/s':>9}")
    all_rec = []
    for content, clips in sorted(by.items()):
        real, rec = [], []
        for c in clips:
            t_s, t_e = c.segments[0]
            L = t_e - t_s
            real.append(travel(c.features[t_s:t_e], lay))
            with torch.no_grad():
                X = ae.encode(torch.from_numpy(np.array(c.features, np.float32))[None], torch.tensor([t_s]),
                              torch.tensor([t_e]))
                f = decode_periods(ae, X, L, periods=3.0)[0].numpy()
            rec.append(travel(f[L:2 * L], lay))
        real, rec = np.array(real), np.array(rec)
        err = rec - real
        all_rec += list(err[:, 0])
        seconds = np.array([(c.segments[0][1] - c.segments[0][0]) / ds.fps for c in clips])
        captions = sorted({c.captions[0] for c in clips})[: args.captions]
        prompts = [p for p in captions for _ in range(args.seeds)]
        seeds = list(range(len(prompts)))
        z, cyc = gen.latents(prompts, seeds)
        gturn, gspeed = [], []
        for i in range(len(prompts)):
            n = max(2, int(round(cyc[i] * gen.fps)))
            f = gen.decode(z[i:i + 1], cyc[i:i + 1], 3 * n)[0].numpy()
            t = travel(f[n:2 * n], lay)
            gturn.append(t[0])
            gspeed.append(np.hypot(t[1], t[2]) / (n / gen.fps))
        gturn = np.array(gturn)
        row = {"clips": len(clips), "real_abs_turn_deg": float(np.median(np.abs(real[:, 0]))),
               "real_signed_turn_deg": float(np.median(real[:, 0])),
               "real_speed_m_s": float(np.median(np.hypot(real[:, 1], real[:, 2]) / seconds)),
               "reconstruction_turn_error_deg": float(np.median(np.abs(err[:, 0]))),
               "reconstruction_turn_bias_deg": float(err[:, 0].mean()),
               "reconstruction_travel_error_m": float(np.median(np.hypot(err[:, 1], err[:, 2]))),
               "generated_abs_turn_deg": float(np.median(np.abs(gturn))),
               "generated_signed_turn_deg": float(gturn.mean()),
               "generated_speed_m_s": float(np.median(gspeed)), "generated_samples": len(prompts)}
        report["contents"][content] = row
        print(f"{content:<22}{len(clips):>4}{row['real_abs_turn_deg']:>11.1f}°"
              f"{row['reconstruction_turn_error_deg']:>8.1f}°{row['reconstruction_turn_bias_deg']:>+8.1f}°"
              f"{row['reconstruction_travel_error_m']:>10.2f}m{row['generated_abs_turn_deg']:>10.1f}°"
              f"{row['generated_signed_turn_deg']:>+8.1f}°{row['generated_speed_m_s']:>8.2f}"
              f"{row['real_speed_m_s']:>9.2f}")
    report["reconstruction_turn_error_deg_all"] = float(np.median(np.abs(all_rec)))
    print(f"all contents: reconstruction turn error {report['reconstruction_turn_error_deg_all']:.1f}° per period")
    write_results(report, args.out)
    return 0


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(main())
