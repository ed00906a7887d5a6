"""Issue 4, "must show": after the mu step the ST-UKF converges sooner than the plain UKF on the same data.

For mu_step seeds 301-305 one closed loop each is recorded (HCC, nominal mu) and replayed through the
strong-tracking filter and the plain UKF (its switch, everything else equal), so both see identical samples.
converge_m is results.json's: the distance after the drum's own crossing of X = 10 m until the estimate
*stays* within +-0.05 of the true mu under it to the end of the low region; entry_m is the distance to its
first sample in that band. Run twice: with the scenario's D2 adhesion field (the shipped mu_step) and with
the field off (the truth is then the set value 0.35, so "stays" measures the step response and not the
tracking of a field that wanders by about the band).

What holds (asserted): the ST-UKF enters the band no later than the plain UKF on every seed, and at least
2x sooner on the median over seeds, with the field on and off. What does not (printed, not asserted): the
claimed >= 2x on converge_m. With the field on neither filter stays within +-0.05 until late in the region
(the truth moves by sigma 0.035 at 1 m correlation, about what the data resolve per metre: model-audit §5),
so converge_m is 15-20 m or never for both and the ratio is about 1; with the field off the plain UKF
stays in the band sooner on most seeds, because the fading factor's false alarms (Zhou & Frank's innovation
moment has a memory of about two samples) make the strong-tracking estimate noisier after the step.
"""

from __future__ import annotations

import numpy as np
import pytest

from uarr.services.experiment.observer_study import SeedComparison, compare_strong_tracking, comparison_table

pytestmark = pytest.mark.closed_loop

SEEDS = (301, 302, 303, 304, 305)
REGION_LENGTH_M = 20.0  # the drum's low region, [10, 30) m


def _check(rows: list[SeedComparison]) -> None:
    assert [r.seed for r in rows] == list(SEEDS)
    for r in rows:
        for figs in (r.plain, r.strong):
            d = figs["drum"]["low"]
            assert d["converge_m"] is None or 0.0 <= d["converge_m"] < REGION_LENGTH_M
            assert d["entry_m"] is not None, f"seed {r.seed}: the drum estimate never reaches the band"
            if d["converge_m"] is not None:
                assert d["entry_m"] <= d["converge_m"]
        p, s = r.plain["drum"]["low"]["entry_m"], r.strong["drum"]["low"]["entry_m"]
        assert p is not None and s is not None
        assert s <= p + 0.02, f"seed {r.seed}: ST enters the band later than the plain UKF ({s:.2f} vs {p:.2f} m)"
    ratios = [r.ratio("drum", "low", "entry_m") for r in rows]
    assert all(v is not None for v in ratios)
    med = float(np.median([v for v in ratios if v is not None]))
    assert med >= 2.0, f"median first-entry ratio plain / ST {med:.2f}"


@pytest.mark.parametrize("field", [True, False], ids=["d2_field_on", "d2_field_off"])
def test_strong_tracking_against_the_plain_ukf_on_the_same_data(field: bool) -> None:
    rows = compare_strong_tracking(SEEDS, field=field)
    print()
    for contact, region in (("drum", "low"), ("drum", "high"), ("rear_left", "low"), ("rear_right", "low")):
        print(comparison_table(rows, contact=contact, region=region) + "\n")
    conv = [r.ratio("drum", "low", "converge_m") for r in rows]
    defined = [v for v in conv if v is not None]
    print(
        "drum low converge_m ratio plain / ST (>= 2 claimed): "
        + ", ".join("—" if v is None else f"{v:.2f}" for v in conv)
        + (f"; median {float(np.median(defined)):.2f} over {len(defined)} seeds" if defined else "")
    )
    _check(rows)
