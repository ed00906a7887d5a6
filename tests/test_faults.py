"""A handful of the fault matrix's most important rows (``bench/faults.py``, issue 16) against the real stack
(``uarr up``, real time, sim and sim-can): a future-stamped and a foreign command never executed, a dropped
sensor reported and recovered, a stalled control stopping the roller, a bus-off latching the CAN gate with
the mission state showing it. Each row checks the behaviour the issue requires; the figures are printed, the
rows' own limits decide (benchmark figures, not timed assertions of this test). ~3 min on 2 cores."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench" / "faults.py"
ROWS = (
    "sensor-imu-drop",
    "sensor-imu-nan",
    "cmd-speed-future-sim",
    "cmd-steering-source-sim",
    "stall-control-sim",
    "cmd-speed-lost-sim-can",
    "bus-off-sim-can",
)


def load_bench():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("uarr_bench_faults", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.closed_loop
@pytest.mark.timeout(600)
def test_the_key_rows_of_the_fault_matrix_pass(tmp_path: Path) -> None:
    bench = load_bench()
    rows = [r for r in bench.matrix() if r.id in ROWS]
    assert {r.id for r in rows} == set(ROWS)
    results = []
    for group in ("sim", "sim-can"):
        results += bench.run_group(group, [r for r in rows if r.group == group], tmp_path)
    for x in results:
        print(f"{'PASS' if x.passed else 'FAIL'} {x.id}: {x.measured} (required: {x.required})")
    failed = [f"{x.id}: {x.measured}" for x in results if not x.passed]
    assert not failed, failed
