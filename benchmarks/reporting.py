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
