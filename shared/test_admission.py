"""Admission of received samples: the key's publishers only, nothing stamped ahead of the clock, nothing
older than (or a repeat of) the last processed sample — and a sample that was not processed leaves no trace."""

from __future__ import annotations

import pytest

from uarr.shared import messages as m
from uarr.shared.admission import Admission
from uarr.shared.codec import DecodeError, Decoder, encode
from uarr.shared.messages import STAMP_MAX_NS

S = 1_000_000_000


def imu(stamp_ns: int, *, source: str = "sim", seq: int = 0) -> m.Imu:
    return m.Imu(stamp_ns=stamp_ns, source=source, seq=seq, ax_mps2=0.0, ay_mps2=0.0, yaw_rate_radps=0.0)


def test_the_topic_table_names_the_publishers() -> None:
    a = Admission.for_key("sensors/imu")
    assert a.sources == ("sim",)
    refused = a.check("sensors/imu", imu(S, source="intruder"), now_ns=S)
    assert refused is not None and refused.reason == "source" and "intruder" in refused.detail
    assert a.check("sensors/imu", imu(S), now_ns=S) is None
    h = Admission.for_key("health/*")  # a wildcard: each key's own service
    health = m.Health(stamp_ns=S, source="control", service="control", uptime_s=1.0)
    assert h.check("health/control", health, now_ns=S) is None
    assert h.check("health/sim", health, now_ns=S) is not None, "control's health on sim's key"
    assert Admission.for_key("no/such/key").sources == ()


def test_a_future_stamp_is_refused_and_does_not_blind_the_key() -> None:
    a = Admission.for_key("sensors/imu")
    now = 100 * S
    for ahead_ns in (1000 * S, STAMP_MAX_NS - now, 21_000_000):
        r = a.check("sensors/imu", imu(now + ahead_ns), now_ns=now)
        assert r is not None and r.reason == "future", ahead_ns
    assert a.check("sensors/imu", imu(now + 19_000_000), now_ns=now) is None, "within the 20 ms tolerance"
    # the refused ones were never committed: the next real sample is admitted
    assert a.check("sensors/imu", imu(now + 10_000_000, seq=1), now_ns=now + 10_000_000) is None


def test_order_and_duplicates_and_commit_after_processing() -> None:
    a = Admission.for_key("state")
    s1 = m.State(stamp_ns=5 * S, source="sensing", seq=3, x_m=0.0, y_m=0.0, yaw_rad=0.0, delta_rad=0.0, vx_mps=0.0,
                 vy_mps=0.0, yaw_rate_radps=0.0, delta_rate_radps=0.0)  # fmt: skip
    assert a.check("state", s1, now_ns=5 * S) is None
    # the handler failed: not committed, so the same sample may come again (and a later one is not blocked)
    assert a.check("state", s1, now_ns=5 * S) is None
    a.commit("state", s1)
    r = a.check("state", s1, now_ns=5 * S)
    assert r is not None and r.reason == "duplicate"
    older = m.State(**{**{f: getattr(s1, f) for f in s1.__struct_fields__}, "stamp_ns": 4 * S, "seq": 4})
    r = a.check("state", older, now_ns=5 * S)
    assert r is not None and r.reason == "out_of_order"
    same_stamp_next = m.State(**{**{f: getattr(s1, f) for f in s1.__struct_fields__}, "seq": 4})
    assert a.check("state", same_stamp_next, now_ns=5 * S) is None


def test_stamps_are_bounded_in_the_codec() -> None:
    dec = Decoder(m.Imu)
    ok = imu(STAMP_MAX_NS)
    assert dec.decode(encode(ok)).stamp_ns == STAMP_MAX_NS
    import msgpack

    raw = msgpack.unpackb(encode(imu(1)))
    raw["stamp_ns"] = 2**64 - 1
    with pytest.raises(DecodeError) as err:
        dec.decode(msgpack.packb(raw))
    assert err.value.kind == "range" and "stamp_ns" in str(err.value)
