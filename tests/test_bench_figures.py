"""The README's figures of issue 16's benchmarks equal the JSON files the benchmarks wrote
(``bench/results/*.json``): the text between each pair of markers is generated from its file by the
benchmark's own ``readme_text`` / ``readme_table``, so a new run is a new file and a regenerated README."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = {  # marker -> (bench script, its results file, renderer)
    "faults": ("faults.py", "faults.json", "readme_table"),
    "command_gate": ("command_gate.py", "command_gate.json", "readme_text"),
    "fuzz": ("fuzz.py", "fuzz.json", "readme_text"),
}


def bench_module(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"uarr_bench_{name[:-3]}", ROOT / "bench" / name)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def block(readme: str, marker: str) -> str:
    m = re.search(rf"<!-- {marker}:begin[^>]*-->\n(.*?)\n<!-- {marker}:end -->", readme, re.S)
    assert m is not None, f"README has no {marker} block"
    return m.group(1)


@pytest.mark.parametrize("marker", sorted(BLOCKS))
def test_readme_figures_are_the_benchmark_files(marker: str) -> None:
    script, results, renderer = BLOCKS[marker]
    text = (ROOT / "bench" / "results" / results).read_text().strip()
    try:
        data = json.loads(text)  # the whole file (command_gate: indented JSON)
    except json.JSONDecodeError:
        data = json.loads(text.splitlines()[-1])  # a run's output: its last line
    expected = getattr(bench_module(script), renderer)(data)
    assert block((ROOT / "README.md").read_text(), marker) == expected, f"regenerate the README's {marker} block"
