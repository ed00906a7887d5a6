"""The site adhesion map: one visit is one measurement, inverse-variance fusion, the settled layer lags by
``settle_s``, the ESRI grid files restore the map, and bad input is counted, never fused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uarr.shared.adhesion_map import NODATA, AdhesionMap, CellEntries, Grid, MapConfig


def _map(**kw: float) -> AdhesionMap:
    return AdhesionMap(Grid(0.0, -2.0, 40, 8, 0.5), MapConfig(**kw))


def _drive(m: AdhesionMap, mu_of_x, *, std: float, t0: float = 0.0, x1: float = 10.0, src: str = "r1/drum") -> float:
    """A contact driving along y = 0 from x 0 to x1 at 1 m/s, one estimate every 10 ms; returns the end time."""
    t = t0
    for x in np.arange(0.0, x1, 0.01):
        m.observe(src, np.array([x, 0.1]), mu_of_x(x), std, t_s=t)
        t += 0.01
    m.end_visits([src])
    return t


def test_grid_covering_and_index() -> None:
    g = Grid.covering(np.array([[0.0, 0.0], [30.0, 1.0]]), cell_m=0.5, margin_m=2.0)
    assert (g.x0_m, g.y0_m, g.cell_m) == (-2.0, -2.0, 0.5)
    assert g.nx == 68 and g.ny == 10
    idx = g.index(np.array([[-2.0, -2.0], [-2.1, 0.0], [math.nan, 0.0], [0.26, 0.0]]))
    assert idx[0] == 0 and idx[1] == -1 and idx[2] == -1
    assert idx[3] == 4 * g.nx + 4
    assert np.allclose(g.centres()[idx[3]], [0.25, 0.25])


def test_one_visit_is_one_measurement() -> None:
    """50 estimates of 0.02 std in one cell are one visit of std 0.02, not 50 of them (correlated)."""
    m = _map()
    _drive(m, lambda x: 0.35, std=0.02, x1=0.49)
    mu, std = m.query(np.array([0.25, 0.1]))
    assert mu == pytest.approx(0.35) and std == pytest.approx(0.02)
    assert m.counts["fused"] == 1
    _drive(m, lambda x: 0.45, std=0.02, x1=0.49, t0=100.0)  # a second pass: inverse-variance mean
    mu, std = m.query(np.array([0.25, 0.1]))
    assert mu == pytest.approx(0.40) and std == pytest.approx(0.02 / math.sqrt(2))


def test_inverse_variance_weights_and_floor() -> None:
    m = _map(std_floor=0.02)
    _drive(m, lambda x: 0.30, std=0.001, x1=0.49)  # floored at 0.02
    _drive(m, lambda x: 0.60, std=0.04, x1=0.49, t0=50.0)
    mu, _ = m.query(np.array([0.25, 0.0]))
    w1, w2 = 1 / 0.02**2, 1 / 0.04**2
    assert mu == pytest.approx((0.30 * w1 + 0.60 * w2) / (w1 + w2))


def test_uncertain_and_bad_estimates_are_counted_not_fused() -> None:
    m = _map(std_max=0.08)
    m.observe("a", np.array([1.0, 0.0]), 0.5, 0.09, t_s=0.0)
    m.observe("a", np.array([1.0, 0.0]), math.nan, 0.01, t_s=0.01)
    m.observe("a", np.array([1.0, 0.0]), 0.5, math.inf, t_s=0.02)
    m.observe("a", np.array([1.0, 0.0]), 0.5, -0.01, t_s=0.03)
    m.observe("a", np.array([500.0, 0.0]), 0.5, 0.01, t_s=0.04)
    m.end_visits()
    assert m.counts == {"fused": 0, "outside": 1, "uncertain": 1, "invalid": 3}
    assert np.isnan(m.query(np.array([1.0, 0.0]))[0])


def test_a_silent_contact_closes_its_visit() -> None:
    m = _map(visit_gap_s=0.5)
    m.observe("a", np.array([1.0, 0.0]), 0.5, 0.03, t_s=0.0)
    m.observe("a", np.array([1.0, 0.0]), 0.5, 0.03, t_s=1.0)  # gap: the first visit is committed, a new one opens
    assert m.counts["fused"] == 1


def test_settled_layer_lags_by_settle_s() -> None:
    m = _map(settle_s=20.0)
    t_end = _drive(m, lambda x: 0.35, std=0.03)
    p = np.array([5.0, 0.0])
    assert np.isfinite(m.query(p, layer="all")[0])
    m.settle(t_end + 5.0)
    assert np.isnan(m.query(p, layer="settled")[0]), "the observer never gets its own last seconds back"
    m.settle(t_end + 20.0)
    mu, std = m.query(p, layer="settled")
    assert mu == pytest.approx(0.35) and m.confident(std)


def test_files_restore_the_map(tmp_path) -> None:
    m = _map()
    _drive(m, lambda x: 0.8 if x < 5 else 0.35 + 0.01 * x, std=0.03)
    files = m.save(tmp_path / "early")
    assert np.isnan(m.query(np.array([2.0, 0.0]), layer="settled")[0]), "a save settles nothing early"
    m.settle()  # as a later session reads it: all of it settled
    files = m.save(tmp_path / "site" / "a")
    assert [f.name for f in files] == ["a.mu.asc", "a.std.asc", "a.visits.asc"]
    text = files[0].read_text().splitlines()
    assert text[:6] == [
        "ncols 40",
        "nrows 8",
        "xllcorner 0.000000",
        "yllcorner -2.000000",
        "cellsize 0.500000",
        "NODATA_value -9999",
    ]
    body = np.loadtxt(files[0], skiprows=6)
    assert body.shape == (8, 40) and (body == NODATA).sum() == 8 * 40 - 20
    assert body[3, 0] == pytest.approx(0.8), "rows run north to south: y in [0, 0.5) is the 4th row from the top"
    back = AdhesionMap.load(tmp_path / "site" / "a")
    pts = m.grid.centres()
    for layer in ("all", "settled"):
        a, b = m.query(pts, layer=layer), back.query(pts, layer=layer)
        assert np.allclose(np.nan_to_num(a[0]), np.nan_to_num(b[0]), rtol=1e-8)
        assert np.array_equal(np.isfinite(a[1]), np.isfinite(b[1]))
    assert np.array_equal(m.cells()[3], back.cells()[3])


def test_a_broken_file_is_refused(tmp_path) -> None:
    m = _map()
    _drive(m, lambda x: 0.5, std=0.03, x1=1.0)
    files = m.save(tmp_path / "b")
    lines = files[1].read_text().splitlines()
    files[1].write_text("\n".join(lines[:-1]) + "\n")  # a row short
    with pytest.raises(ValueError, match="values, header says"):
        AdhesionMap.load(tmp_path / "b")
    files[1].write_text("\n".join(["ncols x", *lines[1:]]) + "\n")
    with pytest.raises(ValueError, match="header"):
        AdhesionMap.load(tmp_path / "b")


def test_cell_entries_fire_once_per_cell() -> None:
    e = CellEntries()
    src = ("d", "l", "r")
    assert e.entered(src, np.array([3, 5, -1])).tolist() == [True, True, False]
    assert e.entered(src, np.array([3, 5, -1])).tolist() == [False, False, False]
    assert e.entered(src, np.array([4, 5, 7])).tolist() == [True, False, True]


def test_the_published_form_restores_both_layers() -> None:
    from uarr.shared.codec import Decoder, encode
    from uarr.shared.messages import SiteAdhesionMap

    m = _map(settle_s=5.0)
    t = _drive(m, lambda x: 0.3 + 0.02 * x, std=0.03)
    m.settle(t)  # only the first few metres are settled
    msg = Decoder(SiteAdhesionMap).decode(encode(m.to_message(site="s", source="mapper", seq=0, stamp_ns=1)))
    back = AdhesionMap.from_message(msg)
    pts = m.grid.centres()
    for layer in ("all", "settled"):
        a, b = m.query(pts, layer=layer), back.query(pts, layer=layer)
        assert np.array_equal(np.isnan(a[0]), np.isnan(b[0]))
        assert np.allclose(np.nan_to_num(a[0]), np.nan_to_num(b[0]))
    assert 0 < len(msg.settled.cells) < len(msg.all.cells)


def test_map_feed_applies_a_lockstep_map_at_its_tick_and_counts_late_ones() -> None:
    from uarr.shared.adhesion_map import MapFeed

    m = _map()
    _drive(m, lambda x: 0.4, std=0.03, x1=2.0)

    def msg(tick: int):  # type: ignore[no-untyped-def]
        return m.to_message(site="s", source="mapper", seq=0, stamp_ns=1, tick=tick)

    rt = MapFeed(delay_ticks=50)
    assert rt.offer(msg(-1)) and rt.current is not None, "real time: at once"
    f = MapFeed(delay_ticks=50)
    assert not f.offer(msg(100), tick_now=120) and f.current is None
    assert not f.at_tick(149) and f.current is None
    assert f.at_tick(150) and f.current is not None and f.late == 0
    assert f.offer(msg(200), tick_now=260) and f.late == 1, "after its tick: applied at once, counted"
