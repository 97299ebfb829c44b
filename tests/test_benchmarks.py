"""Every benchmark script imports against the current core (they are run by hand, not by the suite)."""

import importlib.util
import os

import pytest

BENCHMARKS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks")
SCRIPTS = sorted(f for f in os.listdir(BENCHMARKS) if f.endswith(".py"))


@pytest.mark.parametrize("name", SCRIPTS)
def test_benchmark_imports(name):
    spec = importlib.util.spec_from_file_location(f"benchmark_{name[:-3]}", os.path.join(BENCHMARKS, name))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # the imports and definitions; main() runs only as a script
    if name != "reporting.py":
        assert callable(getattr(module, "main", None)), f"{name} has no main()"
