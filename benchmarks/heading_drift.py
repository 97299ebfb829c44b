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

And over long motions (``long``), as ``python -m core generate`` makes them (repeat mode, one
prompt, 60 minutes at 20 fps, the decoder's motion before the clean-up), with the periods' turn as
the prompt means (``heading="prompt"``, the default) and as decoded (``"free"``):

* **straight walks, runs and in-place contents** at three cycle settings (the predicted cycle,
  0.8 and 1.25 times it): the net heading change after 1, 10 and 60 minutes and how far the
  motion ends from where it began;
* **turning prompts**: the turn rate over the first minute against the real clips of the
  content they name (median over their periods, from the test split).

    .venv/bin/python benchmarks/heading_drift.py [--seeds 4] [--long-seeds 2] [--turning-only]

(``--turning-only`` reruns the turning prompts alone, a minute each, into the file there is.)  In
each long-run row ``corrected`` holds the figures with the correction and ``free`` those without.

writes ``benchmarks/results/heading_drift.json``.
"""

from __future__ import annotations

import argparse
import collections
import json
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
    ap.add_argument("--long-seeds", type=int, default=2, help="samples per prompt and setting of the long runs")
    ap.add_argument("--long-minutes", type=float, default=60.0)
    ap.add_argument("--out", default="benchmarks/results/heading_drift.json")
    ap.add_argument("--turning-only", action="store_true",
                    help="rerun only the turning prompts of the long runs (a minute each) and put them into the "
                         "results file there is, the rest of it kept")
    args = ap.parse_args()
    ds = MotionDataset(args.dataset or default_dataset_dir())
    ae = PhaseAutoencoder.load(args.autoencoder)
    gen = PhaseGenerator.shipped(args.diffusion, args.autoencoder)
    if args.turning_only:
        with open(args.out) as fh:
            report = json.load(fh)
        report["long"]["turning"] = turning_runs(gen, ds, args.long_seeds)
        report["long"]["turning_diffusion"] = args.diffusion
        write_results(report, args.out)
        return 0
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
    report["long"] = long_runs(gen, ds, args.long_seeds, args.long_minutes)
    write_results(report, args.out)
    return 0


#: Long-run prompts: (group, prompt); per group a caption of the corpus and a phrasing it never saw.
STRAIGHT = [("walk", "a person walks forward"), ("walk", "someone strolls straight ahead"),
            ("run", "a person runs forward"), ("run", "a man jogs ahead at a steady pace"),
            ("in place", "a person waves with the right hand"),
            ("in place", "someone stands and waves both arms over the head")]
#: Turning prompts and the content of the corpus whose real clips they are compared with; ``walk-turn``
#: names no side (either turning walk, compared by the size of the turn).
TURNING = [("a person turns left while walking", "walk-turn-left"),
           ("a person walks, curving to the right", "walk-turn-right"),
           ("someone walks in a wide circle to the left", "walk-turn-left"),
           ("a person walks in a circle", "walk-turn"),
           ("an old man keeps walking round and round in circles", "walk-turn")]


def _run(gen, prompt: str, seconds: float, cycle: float | None, seed: int, heading: str):
    from core.synthesis import Segment, Synthesis, SynthesisOptions

    s = Synthesis(gen, [Segment(prompt, seconds, cycle=cycle)],
                  SynthesisOptions(fps=20.0, seed=seed, cleanup=False, heading=heading))
    list(s.run())
    return s.result.motion


def long_runs(gen, ds, seeds: int, minutes: float) -> dict:
    """The ``long`` section of the report (module docstring)."""
    marks = [m for m in (1.0, 10.0, 60.0) if m <= minutes]
    out = {"minutes": minutes, "seeds": seeds, "fps": 20.0, "travel_head": gen.denoiser.travel_head is not None,
           "straight": [], "turning": []}
    print(f"\nlong runs ({minutes:g} min, {seeds} seeds): net heading change after {marks} min")
    for group, prompt in STRAIGHT:
        c0 = float(gen.predicted_cycle([prompt])[0])
        for label, cycle in (("predicted", None), ("x0.8", 0.8 * c0), ("x1.25", 1.25 * c0)):
            row = {"group": group, "prompt": prompt, "cycle": label, "cycle_s": c0 if cycle is None else cycle}
            for heading in ("prompt", "free"):
                key = HEADING_KEYS[heading]
                turns, ends = [], []
                for seed in range(seeds):
                    m = _run(gen, prompt, minutes * 60.0, cycle, seed, heading)
                    yaw = np.degrees(np.unwrap(m.heading()))
                    turns.append([float(yaw[min(len(yaw), int(k * 60 * m.fps)) - 1] - yaw[0]) for k in marks])
                    ends.append(float(np.hypot(*(m.root_positions[-1] - m.root_positions[0])[[0, 2]])))
                turns = np.array(turns)
                row[key] = {f"turn_deg_{k:g}min": {"mean_abs": float(np.abs(turns[:, i]).mean()),
                                                   "worst": float(turns[np.abs(turns[:, i]).argmax(), i])}
                            for i, k in enumerate(marks)}
                row[key]["end_from_start_m"] = float(np.mean(ends))
            out["straight"].append(row)
            last = f"turn_deg_{marks[-1]:g}min"
            print(f"  {group:<9}{prompt:<36}{label:>10}: {row['corrected'][last]['mean_abs']:8.1f}° "
                  f"(free {row['free'][last]['mean_abs']:9.1f}°)")
    out["turning"] = turning_runs(gen, ds, seeds)
    return out


#: Where each heading setting's figures go in a row (``prompt``: the periods' turn as the prompt means).
HEADING_KEYS = {"prompt": "corrected", "free": "free"}


def turning_runs(gen, ds, seeds: int) -> list[dict]:
    """The turn rate (deg/s over a minute) of each :data:`TURNING` prompt, corrected and as decoded,
    against the real clips' (median over the test split's best periods; by size for ``walk-turn``)."""
    from core.train.travel import travel_table

    out = []
    real = {}
    table = travel_table(ds.clips("test"), ds.layout, ds.fps, top=1)
    for i, c in enumerate(table.clip):
        content, rate = table.clips[c].content, float(np.degrees(table.rates[i, 0]))
        real.setdefault(content, []).append(rate)
        if content.startswith("walk-turn-"):
            real.setdefault("walk-turn", []).append(abs(rate))
    for prompt, content in TURNING:
        rates = {}
        for heading in ("prompt", "free"):
            r = []
            for seed in range(seeds):
                m = _run(gen, prompt, 60.0, None, seed, heading)
                yaw = np.degrees(np.unwrap(m.heading()))
                r.append(float(yaw[-1] - yaw[0]) / 60.0)
            rates[HEADING_KEYS[heading]] = {"mean_deg_s": float(np.mean(r)), "mean_abs_deg_s": float(np.mean(np.abs(r))),
                                            "per_seed": r}
        row = {"prompt": prompt, "content": content, **rates,
               "real_deg_s": {"median": float(np.median(real.get(content, [np.nan]))),
                              "clips": len(real.get(content, []))}}
        out.append(row)
        key = "mean_abs_deg_s" if content == "walk-turn" else "mean_deg_s"
        print(f"  {prompt:<52}{rates['corrected'][key]:+7.1f} deg/s (free {rates['free'][key]:+7.1f}; "
              f"real {content} {row['real_deg_s']['median']:+.1f})")
    return out


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    sys.exit(main())
