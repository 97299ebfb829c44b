"""What every benchmark script shares: writing its results file."""

from __future__ import annotations

import json
import os


def write_results(report: dict, path: str) -> None:
    """Write ``report`` as JSON to ``path`` (making its folder) and say where it went."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as fh:
        json.dump(report, fh, indent=1)
    print(f"results: {path}")


def write_tagged(entry: dict, path: str, tag: str) -> None:
    """Put ``entry`` under ``tag`` in the results file at ``path``, keeping the other tags' runs."""
    report = {}
    if os.path.exists(path):
        with open(path) as fh:
            report = json.load(fh)
    report[tag] = entry
    write_results(report, path)
