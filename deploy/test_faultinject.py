"""The outside injectors' pure parts: payloads, the bench topology (the processes, router and namespaces
are exercised by bench/faults.py and tests/test_faults.py)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from uarr.deploy import faultinject as fi
from uarr.shared import messages as m
from uarr.shared.codec import DecodeError, Decoder, decode_any


def test_raw_maps_carry_what_the_encoder_refuses_and_the_decoder_drops() -> None:
    payload = fi.raw("Imu/1", stamp_ns=1, source="sim", seq=0, ax_mps2=math.nan, ay_mps2=0.0, yaw_rate_radps=0.0)
    with pytest.raises(DecodeError) as err:
        Decoder(m.Imu).decode(payload)
    assert err.value.kind == "range"
    assert len(fi.garbage(64, seed=1)) == 64 and fi.garbage(64, seed=1) == fi.garbage(64, seed=1)


def test_padded_messages_are_valid_and_about_the_size_asked() -> None:
    cmd = fi.steering(20.0, stamp_ns=5, seq=7, source="flood")
    big = fi.padded(cmd, 1 << 20)
    assert (1 << 20) - 400 < len(big) < (1 << 20) + 400
    assert decode_any(big) == cmd


def test_a_bus_off_frame_is_an_error_frame_with_the_bus_off_class() -> None:
    fr = decode_any(fi.bus_off_frame(channel="sim"))
    assert isinstance(fr, m.CanFrame) and fr.is_error_frame and fr.arbitration_id & fi.CAN_ERR_BUSOFF


def test_the_bench_topology_restarts_the_services_it_names(tmp_path: Path) -> None:
    topo = tomllib.loads(fi.bench_topology(tmp_path / "t.toml", restart=("control", "sensing")).read_text())
    assert topo["services"]["control"]["restart"] == "on-failure"
    assert topo["services"]["sensing"]["restart"] == "on-failure"
    assert topo["services"]["sim"]["restart"] == "never"
    assert topo["profiles"]["sim-can"]["services"] == ["sim", "sensing", "estimator", "control", "canbridge"]
