"""Command line: ``python -m core data build [--source PATH] [--out DIR]``."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from core.errors import DiffusionPhaseError


def _progress(iterator, desc: str):
    """Drive a ``(done, total)`` generator with a tqdm bar (stderr)."""
    from tqdm import tqdm

    bar = None
    try:
        for done, total in iterator:
            if bar is None:
                bar = tqdm(total=total, desc=desc, unit="clip", file=sys.stderr, mininterval=1.0)
            bar.update(done - bar.n)
    finally:
        if bar is not None:
            bar.close()


def _data_build(args: argparse.Namespace) -> int:
    from core.data.build import BuildConfig, DatasetBuild, format_summary

    config = BuildConfig()
    overrides = {}
    for field in dataclasses.fields(BuildConfig):
        value = getattr(args, field.name, None)
        if value is not None:
            overrides[field.name] = value
    config = dataclasses.replace(config, **overrides)
    build = DatasetBuild(args.source, args.out, config, workers=args.workers, strict=args.strict)
    _progress(build.run(), "building dataset")
    print(format_summary(build.summary))
    print(f"cache: {build.out_dir}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m core", description="DiffusionPhase core tools")
    sub = parser.add_subparsers(dest="command", required=True)
    data = sub.add_parser("data", help="motion datasets").add_subparsers(dest="data_command", required=True)
    b = data.add_parser("build", help="build the dataset cache from BVH clips")
    b.add_argument("--source", help="Bandai archive (.tar.xz), Bandai folder, or BVH folder with "
                   "captions.json/.csv (default: ../shared/data/bandai-namco-motion.tar.xz)")
    b.add_argument("--out", help="cache folder (default: $DIFFPHASE_CACHE/bandai-20fps or "
                   "~/.cache/diffusionphase/bandai-20fps)")
    b.add_argument("--fps", type=float, help="frame rate of the representation (default 20)")
    b.add_argument("--unit", choices=["auto", "m", "cm", "mm", "inch"], help="BVH length unit")
    b.add_argument("--workers", type=int, default=None, help="worker processes (default 2)")
    b.add_argument("--strict", action="store_true", help="stop at the first unusable clip")
    b.set_defaults(func=_data_build)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except DiffusionPhaseError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted; nothing was written", file=sys.stderr)
        return 130
