"""No hand-typed measurement in the README: a measured figure lives in a generated block (``bench/readme_blocks.py``
renders it from a file a command wrote; ``tests/test_bench_figures.py`` keeps it equal), or it is not made.

A paragraph, bullet or table row *outside* the generated blocks and code that carries a figure with a unit and
speaks of a measurement (measured, RMSE, median, p99, jitter, overshoot, …) must be on one of two lists here:

* ``STATED``: design values, assumptions, tolerances and bounds that tests assert, the paper's own numbers —
  figures that are not measurements of this code, each with the reason;
* ``UNSOURCED``: measurements still typed by hand (a one-off run whose command writes no file yet). This is a
  known gap, not an exemption: ``test_no_unsourced_figures`` fails while the list is not empty.

A new measured paragraph, or one whose figures were edited into a stated one, fails the scan; an entry whose text
is no longer in the README fails as stale.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FIGURE = re.compile(r"(?<![\w.])[−+-]?\d[\d,.]*\s?(?:cm|%|×|ms|µs|s|m|m/s|m/s²|°|°/s|kNm|Hz|kB|MB|GB|rad|m g)(?![\w])")
MEASURED = re.compile(
    r"measured|measure[sd]? |RMSE|median|p99|p95|jitter|overshoot|real time|× real|took|faster|slower|"
    r"we got|gives|gave|reached|deviat",
    re.I,
)

# (a unique piece of the paragraph's text, why its figures are not measurements)
STATED: list[tuple[str, str]] = [
    ("Corrections to the paper that the model applies", "the model's corrected values and the errata's numbers"),
    ("| `step_dry`, `step_wet` | track y = 2 m", "the shipped scenarios' definitions (shared/scenarios/*.toml)"),
    ("The disturbance level was calibrated once", "the calibration's outcome, the values the scenario files carry"),
    ("**Compensation in every controller**", "design; the diagnosis it cites carries no figure"),
    ("**End of a run** (`RunMonitor`", "the rule's thresholds (RunMonitor)"),
    ("**Measured online, in health** (`Health.latency_ms`)", "the bridge's cycle and the echo's window as configured"),
    ("**Results**: every `results.json` entry has", "the schema's metric definitions"),
    ("**Measured**, generated from `bench/results/experiments/compaction_S1.json`", "the caption of a generated block"),
    ("Through the services: `tests/test_compaction_stack.py`", "the bounds the test asserts"),
    ("**Clock**: real time on the monotonic clock", "design; the bound tests/test_stack.py asserts"),
    ("| service ← input | one hostile or broken sample could", "the inputs' limits as the code sets them"),
    ("How a safe stop is timed: `sim/truth` carries", "the rows' criteria; the dead time, watchdog and periods as set"),
    ("`results.json` carries, for every run that fed an observer", "the metric's definition and the gate's thresholds"),
    ("**The service** (`services/mapper/`)", "the service's rates and delays as configured"),
    ("*Second-pass low-region RMSE ≥ 15 % lower.*", "the issue's goal; its figures are in the site block"),
    ("**Real time on one machine** misses its goal", "the goal; its figure is in the site block"),
    ("Both viewers join the vehicle's zenoh endpoint", "the configured rates and the goal"),
    ("**The lockstep pipeline** (`shared/lockstep.py`", "the lead's arithmetic from the configured dead time"),
    ("What makes `rti` fast:", "design; the figures are in the nmpc block"),
    ("`bench/latency.py` (the stack as separate processes", "the caption of a generated block"),
    ("Strong tracking against the plain UKF", "the caption of a generated block"),
    ("Checked by `tests/test_sim_can.py`", "the tolerances the test asserts"),
    ("**The model** is the simulator's own plant (`build_plant`", "the test's tolerance and the drive's length"),
    ("Why reverse is harder: from articulation", "the caption of a generated block; 40 ms: the configured dead time"),
    ("**Deployed = tested** (`bench/deployed.py`;", "the caption of a generated block: the scenario's dead time"),
    ("A known part of the gap, not measured separately", "the tick and the configured dead time, by construction"),
    ("`bench/viewer_jitter.py` (issue 7:", "the caption of a generated block: the benchmark's run length"),
    ("- **Tests.** `shared/test_site.py` checks the split", "the bounds the site tests assert"),
    ("- In a cut-short soak every service's RSS stepped up", "the soak's payload sizes; the figures are in rss_burst"),
]

# (a unique piece of the paragraph's text, the measurement still typed by hand and what would source it)
UNSOURCED: list[tuple[str, str]] = []


def prose_units(text: str) -> list[str]:
    """The README's paragraphs, bullets and table rows outside generated blocks, code fences and code spans."""
    text = re.sub(r"<!-- (\w+):begin.*?<!-- \1:end -->", "", text, flags=re.S)
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    units: list[str] = []
    for para in re.split(r"\n\s*\n", text):
        if para.lstrip().startswith("|"):
            units.append(para)  # a table is one unit
        else:
            units += [u for u in re.split(r"\n(?=\s*(?:[*-]|\d+\.) )", para) if u.strip()]
    return units


def plain(unit: str) -> str:
    return re.sub(r"`[^`]*`", "", unit)


DECIMAL = re.compile(r"(?<![\w.])\d+\.\d+")


def is_measured(unit: str) -> bool:
    """A figure with a unit in words of a measurement, or a table of decimal figures (its unit sits in the header)."""
    text = plain(unit)
    if unit.lstrip().startswith("|"):
        return len(DECIMAL.findall(text)) >= 3 or bool(FIGURE.search(text) and MEASURED.search(text))
    return bool(FIGURE.search(text) and MEASURED.search(text))


def measured_units(text: str) -> list[str]:
    return [u for u in prose_units(text) if is_measured(u)]


def listed(unit: str) -> bool:
    flat = " ".join(unit.split())
    return any(" ".join(key.split()) in flat for key, _ in STATED + UNSOURCED)


README = (ROOT / "README.md").read_text()


def test_every_measured_paragraph_is_generated_or_listed() -> None:
    loose = [u for u in measured_units(README) if not listed(u)]
    shown = "\n\n".join(" ".join(u.split())[:240] for u in loose)
    assert not loose, (
        f"{len(loose)} README paragraph(s) carry measured figures typed by hand; move the figures into a generated "
        f"block (bench/readme_blocks.py) or, for a design value, list the paragraph in STATED with the reason:\n\n"
        f"{shown}"
    )


def test_listed_paragraphs_are_still_there() -> None:
    flat = [" ".join(u.split()) for u in prose_units(README)]
    stale = [key for key, _ in STATED + UNSOURCED if not any(" ".join(key.split()) in u for u in flat)]
    assert not stale, f"no longer in the README (outside generated blocks): {stale}"


def test_listed_pieces_are_unique() -> None:
    flat = [" ".join(u.split()) for u in prose_units(README)]
    many = [key for key, _ in STATED + UNSOURCED if sum(" ".join(key.split()) in u for u in flat) > 1]
    assert not many, f"each listed piece must name one paragraph: {many}"


def test_no_unsourced_figures() -> None:
    assert not UNSOURCED, "\n".join(f"{key!r}: {why}" for key, why in UNSOURCED)


def test_the_scan_catches_a_hand_typed_figure() -> None:
    text = "Intro.\n\nWe measured the lateral RMSE at 1.23 cm on step_dry.\n\n"
    text += "<!-- x:begin -->\nRMSE 9 cm\n<!-- x:end -->\n"
    assert [" ".join(u.split()) for u in measured_units(text)] == [
        "We measured the lateral RMSE at 1.23 cm on step_dry."
    ]
    assert measured_units("A constant of 35.9 kNm.\n\n```bash\nRMSE 3 cm\n```\n") == []
    table = "| a | b |\n|---|---|\n| hcc | 1.41 / 2.20 |\n| lqr | 1.93 |\n"
    assert [u.strip() for u in measured_units("Text.\n\n" + table)] == [table.strip()]
