"""The wider repertoire, action by action: what the models make of each action the extra corpora
brought (ACCAD, CMU, DeepMimic), beside the real clips of it.

Per action (the cache's clips whose captions name it, :func:`core.data.captions.extra_captions`):
the clips and minutes in the cache; the evaluator's content probe on motions generated from a
prompt of the action (``--seeds`` samples, ``--seconds`` each, at the models' 20 fps; the share
the probe puts in the action's class, where the evaluator has one); the physical measures of
:func:`core.metrics.physics` (contact ratio, skate, lowest foot, jerk, drift) of the generated
motion against the median of the action's real clips; the root's rise and fall (p95 - p5 of its
height, metres: a jump's, a crouch's or a crawl's mark) of the real clips, of the autoencoder's
reconstruction of them (each clip through its best primary segment, :meth:`PhaseAutoencoder.forward`)
and of the generated motion, so that an action the autoencoder cannot hold is told apart from one the
diffusion does not make; and a filmstrip preview per action (``--previews DIR``), to look at one by one.

    .venv/bin/python benchmarks/new_actions.py --dataset DIR [--diffusion DIR --autoencoder DIR]
        [--evaluator DIR] [--seeds 2] [--previews benchmarks/results/new_actions]

writes ``benchmarks/results/new_actions.json``.  ``--reconstruction-only`` scores an autoencoder alone
(no diffusion, no generation: a minute), to check that it holds every action's movement before a
diffusion is trained on its latents; it writes ``benchmarks/results/new_actions_reconstruction.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from reporting import write_results  # noqa: E402

#: (action, the prompt generated for it): the issue's list, in the words an animator would type.
ACTIONS = [
    ("jump", "a person jumps in place"), ("hop", "a person hops on one leg"),
    ("crouch", "a person crouches down"), ("crawl", "a person crawls on hands and knees"),
    ("lie-down", "a person lies down on the floor"), ("get-up-face-up", "a person gets up from the floor"),
    ("walk-left", "a person sidesteps to the left"), ("pick-up", "a person picks up a box"),
    ("carry", "a person carries a box"), ("punch", "a person punches"), ("kick", "a person kicks"),
    ("cartwheel", "a person does a cartwheel"), ("dance", "a person dances"),
    ("turn-around", "a person turns around on the spot"), ("skip", "a person skips forward"),
    ("climb", "a person climbs"), ("sit", "a person sits down"), ("stand", "a person stands still"),
]
MEASURES = ("contact_ratio", "skate_m_s", "lowest_cm", "jerk", "drift_m_s")
RECON_FRAMES = 600  # the longest stretch of a clip reconstructed (from its start)
TRACED = ("jump", "skip", "sit", "climb", "crouch", "pick-up")  # the root height traces drawn


def every_clip(ds) -> list:
    """The unmirrored clips of every split: train, val, then test (each in the cache's order)."""
    order = ("train", "val", "test")
    return sorted(ds.clips(mirror=False), key=lambda c: order.index(c.split))


def root_range(positions: np.ndarray) -> float:
    """p95 - p5 of the root's height (metres) of joint positions ``(T, J, 3)``, Y up."""
    y = np.asarray(positions)[:, 0, 1]
    return float(np.percentile(y, 95) - np.percentile(y, 5))


def decoded_pair(ae, ds, clip) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """``(real, reconstructed, (a, b))``: joint positions ``(T, J, 3)`` (metres, Y up) of the clip's
    first ``RECON_FRAMES`` frames and of the autoencoder's reconstruction through its best primary
    segment there, ``(a, b)``."""
    import torch

    from core.features import decode

    T = min(len(clip.features), RECON_FRAMES)
    a, b = next(((a, b) for a, b in clip.segments if b < T), (0, T - 1))
    x = torch.from_numpy(np.array(clip.features[:T], np.float32))[None]
    with torch.no_grad():
        rec = ae(x, torch.tensor([a]), torch.tensor([b]), torch.tensor([T]))[0].numpy()
    p = decode(np.asarray(x[0], np.float64), ds.skeleton, ds.fps).positions()
    q = decode(np.asarray(rec, np.float64), ds.skeleton, ds.fps).positions()
    return p, q, (a, b)


def reconstruction(ae, ds, clip) -> dict:
    """The autoencoder's reconstruction of ``clip`` (its first ``RECON_FRAMES`` frames, through its
    best primary segment there), measured on that segment, the part phase repetition plays: root
    range of real and reconstruction, and the mean root height error and root-relative joint error
    (metres).  Outside the segment the decoder sees only Eq. 3's linear lead-in and lead-out."""
    p, q, (a, b) = decoded_pair(ae, ds, clip)
    p, q = p[a:b + 1], q[a:b + 1]
    rel = np.linalg.norm((p - p[:, :1]) - (q - q[:, :1]), axis=-1).mean()
    return {"real_root_range_m": root_range(p), "recon_root_range_m": root_range(q),
            "root_height_error_m": float(np.abs(p[:, 0, 1] - q[:, 0, 1]).mean()), "joint_error_m": float(rel)}


def trace_figure(ae, ds, path: str, actions=TRACED, per_action: int = 2) -> list[str]:
    """A PNG of real against reconstructed root height for ``per_action`` clips of each action
    (the first ones holding it), the encoded segment shaded; returns the clips drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clips = every_clip(ds)
    picked = [c for a in actions for c in [c for c in clips if a in c.content.split("+")][:per_action]]
    if not picked:
        return []
    cols = 2
    rows = (len(picked) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(12, 1.9 * rows), squeeze=False)
    for ax, c in zip(axes.flat, picked):
        p, q, (a, b) = decoded_pair(ae, ds, c)
        real, rec = p[:, 0, 1], q[:, 0, 1]
        t = np.arange(len(real)) / ds.fps
        ax.axvspan(a / ds.fps, b / ds.fps, color="0.9")
        ax.plot(t, real, color="k", lw=1.2, label="real")
        ax.plot(t, rec, color="tab:orange", lw=1.2, label="reconstructed")
        ax.set_title(f"{c.name} ({c.content})", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(picked):]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("root height (m) against time (s): real and reconstructed; shaded: the segment encoded", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return [c.name for c in picked]


def reconstruction_table(ae, ds, actions=None) -> dict:
    """Per action (default :data:`ACTIONS`' and the Bandai ``walk`` and ``wave-right-hand`` for
    comparison): the clips holding it and the median of :func:`reconstruction` over them."""
    clips = every_clip(ds)
    names = actions or [a for a, _ in ACTIONS] + ["walk", "wave-right-hand"]
    out = {}
    for action in names:
        mine = [c for c in clips if action in c.content.split("+")]
        if not mine:
            continue
        rows = [reconstruction(ae, ds, c) for c in mine]
        out[action] = {"clips": len(mine), **{k: float(np.median([r[k] for r in rows])) for k in rows[0]}}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", required=True, help="the union cache (python -m core data build --source bandai --source extra)")
    ap.add_argument("--diffusion", default=None)
    ap.add_argument("--autoencoder", default=None)
    ap.add_argument("--evaluator", default=None, help="an evaluator with the new actions' classes (default: none)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--guidance", type=float, default=None, help="classifier-free guidance (default: the model's)")
    ap.add_argument("--previews", default=os.path.join(ROOT, "benchmarks", "results", "new_actions"))
    ap.add_argument("--out", default=None, help="default benchmarks/results/new_actions.json "
                    "(--reconstruction-only: new_actions_reconstruction.json)")
    ap.add_argument("--reconstruction-only", action="store_true",
                    help="score only the autoencoder's reconstruction of each action's real clips (no diffusion)")
    args = ap.parse_args()
    if args.out is None:
        args.out = os.path.join(ROOT, "benchmarks", "results", "new_actions_reconstruction.json"
                                if args.reconstruction_only else "new_actions.json")
    if args.reconstruction_only:
        from core.autoencoder import PhaseAutoencoder
        from core.checkpoint import shipped
        from core.data.dataset import MotionDataset

        t_start = time.perf_counter()
        ds = MotionDataset(args.dataset)
        ae = PhaseAutoencoder.load(args.autoencoder or shipped("autoencoder")).eval()
        table = reconstruction_table(ae, ds)
        print(f"{'action':<16}{'clips':>6}{'real rise m':>13}{'recon rise m':>14}{'joint err mm':>14}")
        for action, r in table.items():
            print(f"{action:<16}{r['clips']:>6}{r['real_root_range_m']:>13.2f}{r['recon_root_range_m']:>14.2f}"
                  f"{1000 * r['joint_error_m']:>14.0f}")
        png = os.path.splitext(args.out)[0] + ".png"
        drawn = trace_figure(ae, ds, png)
        print(f"root height traces: {png}")
        write_results({"dataset": args.dataset, "autoencoder": args.autoencoder or "shipped", "actions": table,
                       "traces": {"png": os.path.relpath(png, ROOT), "clips": drawn},
                       "run_seconds": round(time.perf_counter() - t_start, 1)}, args.out)
        return 0

    from core.data.dataset import MotionDataset
    from core.features import contact_joints, encode
    from core.generator import PhaseGenerator
    from core.metrics import physics
    from core.preview import filmstrip, prompt_title
    from core.synthesis import Segment, SynthesisOptions, generate

    t_start = time.perf_counter()
    ds = MotionDataset(args.dataset)
    gen = PhaseGenerator.shipped(diffusion=args.diffusion, autoencoder=args.autoencoder)
    rule = gen.autoencoder.contact_rule
    joints = contact_joints(gen.autoencoder.skeleton)
    ev = None
    if args.evaluator:
        from core.evaluator import Evaluator

        ev = Evaluator.load(args.evaluator)
    clips = every_clip(ds)
    os.makedirs(args.previews, exist_ok=True)
    rows = {}
    for action, prompt in ACTIONS:
        mine = [c for c in clips if action in c.content.split("+")]
        real = [physics(ds.motion(c).positions(), ds.fps, joints, rule) for c in mine]
        options = [SynthesisOptions(fps=gen.fps, seed=s, guidance=args.guidance) for s in range(args.seeds)]
        gens = [generate([Segment(prompt, args.seconds)], o, gen).motion for o in options]
        made = [physics(m.positions(), m.fps, joints, rule) for m in gens]
        recon = [reconstruction(gen.autoencoder, ds, c) for c in mine]
        row = {"prompt": prompt, "clips": len(mine), "minutes": round(sum(len(c.features) for c in mine) / ds.fps / 60, 2),
               "generated": {k: float(np.median([m[k] for m in made])) for k in MEASURES},
               "real": {k: float(np.median([m[k] for m in real])) if real else None for k in MEASURES},
               "reconstruction": {k: float(np.median([r[k] for r in recon])) if recon else None
                                  for k in ("real_root_range_m", "recon_root_range_m", "root_height_error_m",
                                            "joint_error_m")},
               "generated_root_range_m": float(np.median([root_range(m.positions()) for m in gens]))}
        if ev is not None and action in ev.contents:
            predicted, _ = ev.classify(ev.embed_features([encode(m) for m in gens]))
            row["probe_share"] = sum(p == action for p in predicted) / len(predicted)
        path = os.path.join(args.previews, f"{action}.png")
        filmstrip(gens[0], path, title=prompt_title([(prompt, args.seconds)], 0), rule=rule)
        row["preview"] = os.path.relpath(path, ROOT)
        rows[action] = row
        g, r = row["generated"], row["real"]
        print(f"{action:<16}{row['clips']:>4} clips {row['minutes']:5.1f} min  contact {g['contact_ratio']:.2f}"
              f" (real {r['contact_ratio'] if r['contact_ratio'] is None else round(r['contact_ratio'], 2)})"
              f"  skate {g['skate_m_s']:.3f}  drift {g['drift_m_s']:.2f} m/s"
              + (f"  root range real {row['reconstruction']['real_root_range_m']:.2f} recon "
                 f"{row['reconstruction']['recon_root_range_m']:.2f} generated {row['generated_root_range_m']:.2f} m"
                 if recon else "")
              + (f"  probe {row['probe_share']:.2f}" if "probe_share" in row else ""))
    write_results({"dataset": args.dataset, "diffusion": args.diffusion or "shipped", "seeds": args.seeds,
                   "seconds": args.seconds, "guidance": gen.resolve_guidance(args.guidance), "actions": rows,
                   "run_seconds": round(time.perf_counter() - t_start, 1)},
                  args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
