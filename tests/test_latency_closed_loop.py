"""Command latency in the closed loop (issue 15), in-process: the delay compensation keeps HCC near its
delay-free figures, an unannounced latency degrades it gracefully, and at 150 ms every controller stays
stable. The full study (S1 and S2, three scenarios, four controllers, 3 seeds) is ``uarr experiment latency``
(README, "Latency"); these are its headline checks on the cheapest scenario, run by CI."""

from __future__ import annotations

from typing import Any

import pytest

from uarr.services.experiment.latency import plan_sweep, run_sweep

CONTROLLERS = ("hcc_mu", "hcc", "lqr", "pid")


def _entry(res: dict[str, Any], ms: str, scenario: str, controller: str) -> dict[str, Any]:
    e: dict[str, Any] = res["latency_ms"][ms]["scenarios"][scenario][controller]
    return e


@pytest.mark.closed_loop
def test_compensated_hcc_mu_at_100_ms_stays_near_its_delay_free_figures() -> None:
    _, res = run_sweep(plan_sweep(["step_dry"], ["hcc_mu"], [0, 100], seeds=3), workers=2)
    _, unc = run_sweep(plan_sweep(["step_dry"], ["hcc_mu"], [100], compensate_ms=0, seeds=3), workers=2)
    e0, e100, u100 = (
        _entry(res, "0", "step_dry", "hcc_mu"),
        _entry(res, "100", "step_dry", "hcc_mu"),
        _entry(unc, "100", "step_dry", "hcc_mu"),
    )
    print(
        f"\nstep_dry hcc_mu, 3 seeds: RMSE 0 ms {e0['lateral_rmse_cm']:.2f}, 100 +- 20 ms compensated "
        f"{e100['lateral_rmse_cm']:.2f}, uncompensated {u100['lateral_rmse_cm']:.2f} cm; overshoot "
        f"{e0['overshoot_pct']:.2f} / {e100['overshoot_pct']:.2f} / {u100['overshoot_pct']:.2f} %"
    )
    assert e0["completed"] and e100["completed"] and u100["completed"]
    assert e100["lateral_rmse_cm"] <= 1.2 * e0["lateral_rmse_cm"]
    assert e100["overshoot_pct"] <= 3.0
    assert e100["overshoot_pct"] < 0.5 * u100["overshoot_pct"], "the compensation is what keeps the overshoot"


@pytest.mark.closed_loop
def test_an_unannounced_latency_degrades_gracefully() -> None:
    """Configured 0, real 60 +- 12 ms: the controllers compensate only the state's age; still stable."""
    _, res = run_sweep(plan_sweep(["step_dry"], ["hcc", "lqr"], [60], compensate_ms=0, seeds=1), workers=2)
    for c in ("hcc", "lqr"):
        e = _entry(res, "60", "step_dry", c)
        print(f"\nunannounced 60 ms, {c}: RMSE {e['lateral_rmse_cm']:.2f} cm, overshoot {e['overshoot_pct']:.1f} %")
        assert e["completed"], c
        assert e["lateral_max_abs_cm"] < 10.0 and e["overshoot_pct"] < 20.0, c


@pytest.mark.closed_loop
def test_every_controller_stays_stable_at_150_ms() -> None:
    _, res = run_sweep(plan_sweep(["step_dry", "line_wet"], CONTROLLERS, [150], seeds=1), workers=2)
    for sc in ("step_dry", "line_wet"):
        for c in CONTROLLERS:
            e = _entry(res, "150", sc, c)
            assert e["completed"], f"{sc}/{c}: {e['end_reason']}"
            assert e["lateral_max_abs_cm"] < 50.0, f"{sc}/{c}: {e['lateral_max_abs_cm']:.1f} cm"
