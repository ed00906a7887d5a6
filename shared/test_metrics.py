"""Adhesion-estimate, leg and compaction metrics on scripted signals with known answers (``uarr.shared.metrics``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.shared.metrics import (
    MuRegionMetrics,
    compaction_progress,
    decimate_poses,
    direction_metrics,
    leg_metrics,
    mu_band_entry_m,
    mu_converge_m,
    mu_region_metrics,
)

DX = 1.0 / 64.0  # exact in binary, so that window bounds fall on samples


def _x(start_m: float, end_m: float) -> np.ndarray:
    return start_m + DX * np.arange(round((end_m - start_m) / DX))


def test_converge_is_the_sample_after_the_last_one_outside_the_band() -> None:
    x = _x(10.0, 30.0)
    truth = np.full_like(x, 0.35)
    est = 0.35 + 0.4 * np.exp(-(x - 10.0) / 0.5)  # enters the band at 10 + 0.5 ln 8 = 11.04 m
    d_in = 0.5 * math.log(8.0)
    first_in = x[np.argmax(x - 10.0 > d_in)] - 10.0  # the first sample strictly past the crossing
    assert mu_converge_m(x, est, truth, start_m=10.0, end_m=30.0) == pytest.approx(first_in, abs=1e-12)
    assert mu_band_entry_m(x, est, truth, start_m=10.0, end_m=30.0) == pytest.approx(first_in, abs=1e-12)
    # a later excursion (0.06 over [20, 20.5) m) moves the convergence past it, not the first entry
    est2 = est.copy()
    est2[(x >= 20.0) & (x < 20.5)] = 0.41
    assert mu_converge_m(x, est2, truth, start_m=10.0, end_m=30.0) == pytest.approx(10.5, abs=1e-12)
    assert mu_band_entry_m(x, est2, truth, start_m=10.0, end_m=30.0) == pytest.approx(first_in, abs=1e-12)
    # ... unless the window ends before it
    assert mu_converge_m(x, est2, truth, start_m=10.0, end_m=20.0) == pytest.approx(first_in, abs=1e-12)
    # exactly on the band edge counts as inside; just outside does not
    edge = truth + 0.05
    assert mu_converge_m(x, edge, truth, start_m=10.0, end_m=30.0, band=0.05) == 0.0
    assert mu_converge_m(x, edge + 1e-9, truth, start_m=10.0, end_m=30.0, band=0.05) is None


def test_never_converging_and_empty_windows_are_none() -> None:
    x = _x(0.0, 10.0)
    truth = np.full_like(x, 0.8)
    est = np.full_like(x, 0.7)
    est[-1] = 0.8  # only the last sample inside: still "converged", 1 sample before the end
    assert mu_converge_m(x, est, truth, start_m=0.0, end_m=10.0) == pytest.approx(10.0 - DX)
    est[-1] = 0.7
    assert mu_converge_m(x, est, truth, start_m=0.0, end_m=10.0) is None
    assert mu_band_entry_m(x, est, truth, start_m=0.0, end_m=10.0) is None
    est[-1] = math.nan  # a NaN estimate is not within any band
    assert mu_converge_m(x, np.where(x < 5.0, 0.8, est), truth, start_m=0.0, end_m=10.0) is None
    assert mu_converge_m(x, est, truth, start_m=20.0, end_m=30.0) is None
    m = mu_region_metrics(x, est, truth, start_m=20.0, end_m=30.0)
    assert m.converge_m is None and math.isnan(m.rmse) and math.isnan(m.rmse_all) and math.isnan(m.mean)


def test_converge_is_measured_from_the_window_start_at_the_contacts_own_position() -> None:
    """A rear wheel 3.125 m behind the drum meets the change later: on its own position it converges 1.5 m
    after its own crossing, as the drum does; measured on the drum's position it would be 4.625 m."""
    x_drum = _x(0.0, 30.0)
    x_rear = x_drum - 3.125
    for x in (x_drum, x_rear):
        truth = np.where(x < 10.0, 0.8, 0.35)
        est = np.where(x < 11.5, 0.8, 0.35)
        assert mu_converge_m(x, est, truth, start_m=10.0, end_m=30.0) == pytest.approx(1.5, abs=1e-12)
    truth_r, est_r = np.where(x_rear < 10.0, 0.8, 0.35), np.where(x_rear < 11.5, 0.8, 0.35)
    assert mu_converge_m(x_drum, est_r, truth_r, start_m=10.0, end_m=30.0) == pytest.approx(4.625, abs=1e-12)


def test_region_metrics_exclude_the_transient_and_include_it_in_rmse_all() -> None:
    x = _x(10.0, 30.0)  # 1280 samples
    truth = np.full_like(x, 0.35)
    k0 = 128  # 2 m of transient at +0.3, then +-0.01 alternating
    est = np.where(np.arange(x.size) % 2 == 0, 0.36, 0.34)
    est[:k0] = 0.65
    m = mu_region_metrics(x, est, truth, start_m=10.0, end_m=30.0)
    assert isinstance(m, MuRegionMetrics)
    assert m.converge_m == pytest.approx(2.0, abs=1e-12)
    assert m.rmse == pytest.approx(0.01, rel=1e-9)
    assert m.mean == pytest.approx(0.35, abs=1e-12)
    n = x.size
    assert m.rmse_all == pytest.approx(math.sqrt((k0 * 0.3**2 + (n - k0) * 0.01**2) / n), rel=1e-9)
    assert m.as_dict() == {"rmse": m.rmse, "rmse_all": m.rmse_all, "mean": m.mean, "converge_m": m.converge_m}


def test_region_metrics_fall_back_to_the_whole_window_when_never_converged() -> None:
    x = _x(0.0, 10.0)
    truth = np.full_like(x, 0.8)
    est = np.where(np.arange(x.size) % 2 == 0, 0.7, 0.6)  # errors -0.1 / -0.2, never inside
    m = mu_region_metrics(x, est, truth, start_m=0.0, end_m=10.0)
    assert m.converge_m is None
    assert m.rmse == m.rmse_all == pytest.approx(math.sqrt((0.1**2 + 0.2**2) / 2), rel=1e-9)
    assert m.mean == pytest.approx(0.65, abs=1e-12)


def test_shapes_must_match() -> None:
    with pytest.raises(ValueError, match="1-D arrays of one length"):
        mu_converge_m(np.zeros(3), np.zeros(4), np.zeros(3), start_m=0.0, end_m=1.0)


# --------------------------------------------------------------------------------------------------------
# legs
# --------------------------------------------------------------------------------------------------------


def _alt(n: int, a_m: float) -> np.ndarray:
    """+a, -a, +a, ...: RMSE and max |e| both a."""
    return np.where(np.arange(n) % 2 == 0, a_m, -a_m)


def test_legs_split_the_samples_by_leg() -> None:
    """Three legs (forward, reverse, forward) with +-2, +-6 and +-12 cm errors: each leg's figures are its own."""
    e = np.concatenate([_alt(100, 0.02), _alt(50, 0.06), _alt(40, 0.12)])
    leg = np.repeat([0, 1, 2], [100, 50, 40])
    legs = leg_metrics(e, leg, directions=(1, -1, 1), lengths_m=(25.0, 25.0, 20.0))
    assert [lg.direction for lg in legs] == [1, -1, 1]
    assert [lg.length_m for lg in legs] == [25.0, 25.0, 20.0]
    assert [lg.figures.lateral_rmse_cm for lg in legs] == pytest.approx([2.0, 6.0, 12.0])
    assert [lg.figures.lateral_max_abs_cm for lg in legs] == pytest.approx([2.0, 6.0, 12.0])
    assert [lg.figures.within_5cm_pct for lg in legs] == [100.0, 0.0, 0.0]
    assert [lg.figures.within_10cm_pct for lg in legs] == [100.0, 100.0, 0.0]
    assert [lg.figures.samples for lg in legs] == [100, 50, 40]
    assert set(legs[1].as_dict()) == {
        "direction", "length_m", "lateral_rmse_cm", "lateral_max_abs_cm", "within_5cm_pct", "within_10cm_pct"
    }  # fmt: skip
    # a leg's RMSE is not the run's: the run's RMSE mixes them
    whole = math.sqrt((100 * 2.0**2 + 50 * 6.0**2 + 40 * 12.0**2) / 190)
    assert legs[0].figures.lateral_rmse_cm != pytest.approx(whole)
    pooled = direction_metrics(e, leg, directions=(1, -1, 1))
    assert pooled["reverse"].lateral_rmse_cm == pytest.approx(6.0) and pooled["reverse"].samples == 50
    assert pooled["forward"].lateral_rmse_cm == pytest.approx(math.sqrt((100 * 4.0 + 40 * 144.0) / 140))
    assert pooled["forward"].within_5cm_pct == pytest.approx(100.0 * 100 / 140)


def test_a_leg_never_reached_has_no_figures_and_lengths_fall_back_to_progress() -> None:
    e = _alt(80, 0.03)
    leg = np.repeat([0, 1], [60, 20])
    x = np.concatenate([np.linspace(0.0, 10.0, 60), np.linspace(10.0, 7.5, 20)])
    legs = leg_metrics(e, leg, directions=[1, -1, 1], progress_m=x)
    assert legs[0].length_m == pytest.approx(10.0) and legs[1].length_m == pytest.approx(2.5)
    assert legs[2].figures.samples == 0 and math.isnan(legs[2].figures.lateral_rmse_cm)
    assert math.isnan(legs[2].length_m)
    # a log without leg tracking: one forward leg over every sample
    [only] = leg_metrics(e, np.zeros(0, dtype=int), directions=(1,))
    assert only.figures.samples == 80 and only.figures.lateral_rmse_cm == pytest.approx(3.0)
    assert direction_metrics(e, np.zeros(0, dtype=int), directions=(1,))["reverse"].samples == 0


def test_leg_inputs_are_checked() -> None:
    e = np.zeros(10)
    with pytest.raises(ValueError, match="leg: need one leg per sample"):
        leg_metrics(e, np.zeros(9, dtype=int), directions=(1,))
    with pytest.raises(ValueError, match=r"leg: values must lie in \[0, 2\)"):
        leg_metrics(e, np.full(10, 2), directions=(1, -1))
    with pytest.raises(ValueError, match="directions: each must be"):
        leg_metrics(e, np.zeros(10, dtype=int), directions=(0,))
    with pytest.raises(ValueError, match="lengths_m: need one length per leg"):
        leg_metrics(e, np.zeros(10, dtype=int), directions=(1, -1), lengths_m=(1.0,))


# --------------------------------------------------------------------------------------------------------
# compaction progress
# --------------------------------------------------------------------------------------------------------

LF1_M = 0.30
DRUM_M = 2.13
AREA = np.array([[0.0, -1.0], [20.0, -1.0], [20.0, 1.0], [0.0, 1.0]])  # inside the drum's 2.13 m


def _shuttle_cg(passes: int, *, step_m: float = 0.008) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drum-body CG poses of ``passes`` passes along y = 0 (forward, reverse, ...), the contact from x = -1 m to
    21 m, heading 0 throughout (the roller reverses, it does not turn), a 2 s stop at each end."""
    fwd = np.arange(-1.0, 21.0 + 1e-9, step_m)
    xs = [np.full(200, fwd[0])]
    for k in range(passes):
        xs += [fwd if k % 2 == 0 else fwd[::-1], np.full(200, fwd[-1] if k % 2 == 0 else fwd[0])]
    contact = np.concatenate(xs)
    return contact - LF1_M, np.zeros_like(contact), np.zeros_like(contact)


@pytest.mark.parametrize(
    ("passes", "target", "at", "above"), [(2, 2, 100.0, 0.0), (4, 2, 100.0, 100.0), (1, 2, 0.0, 0.0)]
)
def test_a_lane_driven_perfectly_reaches_its_target(passes: int, target: int, at: float, above: float) -> None:
    x, y, yaw = _shuttle_cg(passes)
    prog, cov = compaction_progress(
        x, y, yaw, area_xy_m=AREA, target_passes=target, lf1_m=LF1_M, drum_width_m=DRUM_M, cell_m=0.1
    )
    assert prog.at_target_pct == pytest.approx(at) and prog.above_target_pct == pytest.approx(above)
    assert prog.cell_m == 0.1 and prog.target_passes == target
    assert int(cov.passes.max()) == passes


def test_compaction_counts_the_drum_contact_not_the_cg() -> None:
    """Stopping with the CG 0.1 m short of the area's far edge still rolls it: the contact is 0.3 m ahead."""
    contact = np.arange(-1.0, 20.2, 0.01)
    for offset_m, full in ((LF1_M, True), (0.0, False)):
        x = contact - LF1_M  # CG positions
        prog, _ = compaction_progress(
            x, np.zeros_like(x), np.zeros_like(x), area_xy_m=AREA, target_passes=1, lf1_m=offset_m, drum_width_m=DRUM_M
        )
        assert (prog.at_target_pct == pytest.approx(100.0)) is full, offset_m


def test_decimated_poses_give_the_same_progress_as_every_pose() -> None:
    """A weaving lane (yaw following the curve): feeding every 5 cm matches feeding every pose."""
    s = np.arange(-1.0, 21.0, 0.008)
    y = 0.3 * np.sin(2 * np.pi * s / 10.0)
    yaw = np.arctan(0.3 * 2 * np.pi / 10.0 * np.cos(2 * np.pi * s / 10.0))
    x = np.concatenate([s, s[::-1]]) - LF1_M * np.cos(np.concatenate([yaw, yaw[::-1]]))
    y2 = np.concatenate([y, y[::-1]]) - LF1_M * np.sin(np.concatenate([yaw, yaw[::-1]]))
    yaw2 = np.concatenate([yaw, yaw[::-1]])
    kw = {"area_xy_m": AREA, "target_passes": 2, "lf1_m": LF1_M, "drum_width_m": DRUM_M}
    full, _ = compaction_progress(x, y2, yaw2, min_step_m=0.0, **kw)  # type: ignore[arg-type]
    coarse, _ = compaction_progress(x, y2, yaw2, min_step_m=0.05, **kw)  # type: ignore[arg-type]
    assert 50.0 < full.at_target_pct < 100.0, "the weave leaves the area's edges short: a non-trivial case"
    assert coarse.at_target_pct == pytest.approx(full.at_target_pct, abs=0.2)
    k = decimate_poses(x, y2, yaw2, min_step_m=0.05)
    assert k[0] == 0 and k[-1] == x.size - 1 and k.size < x.size / 4


def test_compaction_inputs_are_checked() -> None:
    x = np.zeros(5)
    with pytest.raises(ValueError, match="target_passes"):
        compaction_progress(x, x, x, area_xy_m=AREA, target_passes=0, lf1_m=LF1_M, drum_width_m=DRUM_M)
    with pytest.raises(ValueError, match="area_xy_m"):
        compaction_progress(x, x, x, area_xy_m=np.zeros(4), target_passes=1, lf1_m=LF1_M, drum_width_m=DRUM_M)
