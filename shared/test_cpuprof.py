"""CPU attribution by phase: nested phases are exclusive (a publish inside a handler is the publish's), the
rest is the loop's, and the report adds up to the main thread's time."""

from __future__ import annotations

import itertools

import pytest

from uarr.shared import cpuprof


def test_nested_phases_are_exclusive_and_the_rest_is_the_loops(monkeypatch: pytest.MonkeyPatch) -> None:
    ticks = itertools.count(0, 10)  # every clock read advances 10 ns
    monkeypatch.setattr(cpuprof.time, "thread_time_ns", lambda: next(ticks))
    monkeypatch.setattr(cpuprof.time, "perf_counter_ns", lambda: 0)
    ph = cpuprof.Phases()  # t = 0
    ph.enter("compute")  # loop 0..10
    ph.enter("publish")  # compute 10..20
    ph.leave()  # publish 20..30
    ph.leave()  # compute 30..40
    ph.enter("decode")  # loop 40..50
    ph.leave()  # decode 50..60
    assert dict(ph.ns) == {"loop": 20, "compute": 20, "publish": 10, "decode": 10}
    assert ph.calls == {"compute": 1, "publish": 1, "decode": 1}
    r = ph.report()  # loop 60..70
    phases = r["phases_ns"]
    assert isinstance(phases, dict) and phases["loop"] == 30
    assert sum(phases.values()) == r["main_thread_ns"]


def test_off_without_the_variable(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.delenv(cpuprof.ENV, raising=False)
    cpuprof.write("sim")  # nothing to write, nowhere
    monkeypatch.setenv(cpuprof.ENV, str(tmp_path))
    cpuprof.write("sim")
    assert (tmp_path / "sim.json").exists()
