"""The README's figures of issue 16's benchmarks equal the JSON files the benchmarks wrote
(``bench/results/*.json``): the text between each pair of markers is what ``bench/readme_blocks.py``
generates from its file with the benchmark's own renderer, so a new run is a new file and a regenerated
README, never hand-typed figures."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("uarr_bench_readme_blocks", ROOT / "bench" / "readme_blocks.py")
assert spec is not None and spec.loader is not None
blocks = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = blocks
spec.loader.exec_module(blocks)


@pytest.mark.parametrize("marker", sorted(blocks.BLOCKS))
def test_readme_figures_are_the_benchmark_files(marker: str) -> None:
    m = blocks.pattern(marker).search((ROOT / "README.md").read_text())
    assert m is not None, f"README has no {marker} block"
    assert m.group(2) == blocks.render(marker) + "\n", f"run python bench/readme_blocks.py ({marker})"
