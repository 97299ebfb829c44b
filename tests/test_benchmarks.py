"""Every benchmark script imports against the current core (they are run by hand, not by the suite)."""

import os

import pytest

from benchmark_modules import load_benchmark

BENCHMARKS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")
SCRIPTS = sorted(f for f in os.listdir(BENCHMARKS) if f.endswith(".py"))


@pytest.mark.parametrize("name", SCRIPTS)
def test_benchmark_imports(name):
    module = load_benchmark(name[:-3])  # the imports and definitions; main() runs only as a script
    if name != "reporting.py":
        assert callable(getattr(module, "main", None)), f"{name} has no main()"


def test_gpu_train_without_a_gpu_says_so_and_writes_nothing(tmp_path):
    """``benchmarks/gpu_train.py`` (issue 21) measures GPU training; with no GPU to see (none here, or
    hidden by ``CUDA_VISIBLE_DEVICES``) it exits 0 and writes neither its result file nor anything else."""
    import subprocess
    import sys

    default = os.path.join(BENCHMARKS, "results", "gpu_train.json")
    before = os.stat(default).st_mtime_ns if os.path.exists(default) else None
    out = tmp_path / "gpu_train.json"
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, os.path.join(BENCHMARKS, "gpu_train.py"), "--out", str(out)], env=env,
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "no CUDA GPU" in run.stdout and "nothing was written" in run.stdout
    assert not out.exists() and os.listdir(tmp_path) == []
    assert (os.stat(default).st_mtime_ns if os.path.exists(default) else None) == before


def test_a_tagged_run_replaces_its_tag_and_keeps_the_others(tmp_path):
    """``reporting.write_tagged`` (free_phrasing.py, phase_amplitude.py): each run lives under its tag."""
    import json

    reporting = load_benchmark("reporting")
    path = tmp_path / "sub" / "results.json"
    reporting.write_tagged({"ratio": 1.0}, str(path), "before")
    reporting.write_tagged({"ratio": 0.7}, str(path), "after")
    reporting.write_tagged({"ratio": 0.9}, str(path), "after")
    assert json.loads(path.read_text()) == {"before": {"ratio": 1.0}, "after": {"ratio": 0.9}}
