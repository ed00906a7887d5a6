"""Regenerate the README's benchmark blocks from ``bench/results/*.json`` (the generated text between the
``<!-- NAME:begin ... -->`` / ``<!-- NAME:end -->`` markers; ``tests/test_bench_figures.py`` checks them).

Usage: python bench/readme_blocks.py
"""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]
BLOCKS: dict[str, tuple[str, str | tuple[str, ...], str]] = {  # marker -> (script, its results file(s), renderer)
    "faults": ("faults.py", "faults.json", "readme_table"),
    "command_gate": ("command_gate.py", "command_gate.json", "readme_text"),
    "fuzz": ("fuzz.py", "fuzz.json", "readme_text"),
    "soak": ("soak.py", "soak.json", "readme_text"),
    "rss_burst": ("rss_burst.py", "rss_burst.json", "readme_text"),
    "latency": ("latency.py", "latency.json", "readme_text"),
    "pipeline": ("latency.py", "latency.json", "readme_pipeline"),
    "reverse": ("reverse.py", "reverse.json", "readme_text"),
    "deployed": ("deployed.py", "deployed.json", "readme_text"),
    "deployed_normal": ("deployed.py", "deployed_normal.json", "readme_text"),
    "viewer_jitter": ("viewer_jitter.py", ("viewer_jitter.json", "viewer_jitter_rt0.json"), "readme_text"),
    "reverse_limit": ("reverse_limit.py", ("reverse_limit.json", "reverse.json"), "readme_text"),
    "reverse_saturation": ("reverse_saturation.py", "reverse_saturation.json", "readme_text"),
    "reverse_saturation_wet": ("reverse_saturation.py", "reverse_saturation_shuttle_wet.json", "readme_text"),
    "sim_speed": ("sim_speed.py", "sim_speed.json", "readme_text"),
    "nmpc": ("nmpc.py", "nmpc.json", "readme_text"),
    "ukf": ("ukf.py", "ukf.json", "readme_text"),
    "st_compare": ("ukf.py", "ukf.json", "readme_compare"),
    "identification": ("identification.py", "identification.json", "readme_result"),
    "identifiability": ("identification.py", "identification.json", "readme_identifiability"),
    "identification_limits": ("identification.py", "identification.json", "readme_limits"),
    "suite": ("suite.py", "suite.json", "readme_text"),
    "site": ("site.py", "site.json", "readme_text"),
    # the in-process experiments (bench/experiments.py keeps each one's results.json); a renderer of several
    # files takes them as {name: results}
    "ranking": ("experiments.py", ("experiments/paper_S1.json", "experiments/paper_S2.json"), "readme_ranking"),
    "estimator": ("experiments.py", ("experiments/paper_S1.json",), "readme_estimator"),
    "latency_sweep": (
        "experiments.py",
        (
            "experiments/latency_S1.json",
            "experiments/latency_S2.json",
            "experiments/latency_unannounced.json",
            "experiments/latency_unannounced_S2.json",
        ),
        "readme_latency",
    ),
    "compaction": (
        "experiments.py",
        ("experiments/compaction_S1.json", "experiments/compaction_S2.json"),
        "readme_compaction",
    ),
}


def bench_module(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"uarr_bench_{name[:-3]}", ROOT / "bench" / name)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def load(results: str) -> dict:  # type: ignore[type-arg]
    text = (ROOT / "bench" / "results" / results).read_text().strip()
    try:
        return json.loads(text)  # type: ignore[no-any-return]
    except json.JSONDecodeError:
        return json.loads(text.splitlines()[-1])  # type: ignore[no-any-return]


def render(marker: str) -> str:
    script, results, renderer = BLOCKS[marker]
    fn = getattr(bench_module(script), renderer)
    if isinstance(results, tuple):
        return fn({Path(r).stem: load(r) for r in results})  # type: ignore[no-any-return]
    return fn(load(results))  # type: ignore[no-any-return]


def pattern(marker: str) -> re.Pattern[str]:
    return re.compile(rf"(<!-- {marker}:begin[^>]*-->\n)(.*?)(<!-- {marker}:end -->)", re.S)


def main() -> int:
    path = ROOT / "README.md"
    text = path.read_text()
    for marker in BLOCKS:
        body = render(marker)
        text, n = pattern(marker).subn(lambda m, b=body: m.group(1) + b + "\n" + m.group(3), text)
        if n != 1:
            print(f"README: no {marker} block", file=sys.stderr)
            return 1
    path.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
