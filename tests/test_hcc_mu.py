"""The adhesion estimate fed back to the NMPC (paper §5.3): on ``mu_step`` the ST-UKF's live mu lowers the
low-region lateral RMSE and error range against HCC with the nominal mu (paper: 16.31 % and 20.62 %).
Marked ``closed_loop``; three seeds, means compared (single seeds scatter by a factor 2-3 at the
calibrated disturbance level)."""

from __future__ import annotations

import numpy as np
import pytest

from uarr.services.experiment.paper import results, run_matrix

pytestmark = pytest.mark.closed_loop


def test_hcc_mu_lowers_the_low_region_rmse_and_range() -> None:
    logs = run_matrix(["mu_step"], ["hcc", "hcc_mu"], seeds=3, workers=2)
    res = results(logs)
    cmp = res["meta"]["mu_step_comparison"]
    per = res["scenarios"]["mu_step"]
    print(
        f"\nmu_step low region: RMSE hcc {per['hcc']['regions']['low']['lateral_rmse_cm']:.2f} -> hcc_mu "
        f"{per['hcc_mu']['regions']['low']['lateral_rmse_cm']:.2f} cm ({cmp['rmse_reduction_pct']:.1f} %), "
        f"range {cmp['range_hcc_cm']:.1f} -> {cmp['range_hcc_mu_cm']:.1f} cm ({cmp['range_reduction_pct']:.1f} %)"
    )
    assert cmp["rmse_reduction_pct"] > 0.0
    assert cmp["range_reduction_pct"] > 0.0
    # the drum's estimate in the low region is the adhesion there (0.35), not the nominal 0.8 the plain HCC uses
    mu = per["hcc_mu"]["mu"]
    print(
        "hcc_mu adhesion estimate (contact, region: rmse / rmse_all / mean / converge_m per seed): "
        + "; ".join(
            f"{c} {r}: {v['rmse']:.3f} / {v['rmse_all']:.3f} / {v['mean']:.3f} / "
            + ", ".join(str(None if e["mu"][c][r]["converge_m"] is None else round(e["mu"][c][r]["converge_m"], 2))
                        for e in per["hcc_mu"]["per_seed"])
            for c, regions in mu.items()
            for r, v in regions.items()
        )
    )  # fmt: skip
    assert abs(mu["drum"]["low"]["mean"] - 0.35) < 0.05 and mu["drum"]["low"]["rmse_all"] < 0.1
    assert "mu" not in per["hcc"], "no observer ran for the nominal HCC"
    assert all(np.isfinite(log.mu_used).all() for log in logs)
