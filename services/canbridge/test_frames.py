"""The DBC and the E2E protection: check values, round trips through cantools, and detection of every
single-bit error in a protected frame."""

from __future__ import annotations

import cantools
import pytest

from uarr.services.canbridge import frames as f


def test_crc8_is_sae_j1850_with_autosars_check_value() -> None:
    assert f.crc8_j1850(b"123456789") == 0x4B  # AUTOSAR CRC library spec, CRC8 SAE J1850 check value
    assert f.crc8_j1850(b"\x00\x00\x00\x00") == 0x59  # AUTOSAR's first example for Crc_CalculateCRC8


def test_dbc_documents_bus_speed_and_cycle_times() -> None:
    db = f.database()
    assert db.dbc.attributes["Baudrate"].value == 500_000
    cycles = {m.name: m.cycle_time for m in db.messages}
    assert cycles["STEER_CMD"] == 10 and cycles["DRIVE_CMD"] == 20
    assert cycles["STEER_FB"] == 10 and cycles["DRIVE_FB"] == 20 and cycles["STEER_HB"] == 100
    for fid in f.E2E_IDS:
        names = {s.name for s in db.get_message_by_frame_id(fid).signals}
        assert {"CRC", "Counter"} <= names


def test_command_round_trip_through_the_dbc() -> None:
    fr = f.steering_command(angle_rad=-12.348, rate_limit_radps=6.5, enable=True, counter=7)
    d = f.decode(fr)
    assert isinstance(d, f.Decoded) and d.name == "STEER_CMD" and d.crc_ok and d.counter == 7
    assert d.signals["AngleTarget_rad"] == pytest.approx(-12.348, abs=0.002)
    assert d.signals["RateLimit_radps"] == pytest.approx(6.5, abs=0.0005)
    # an independent decode with cantools itself gives the same values
    raw = cantools.database.load_file(str(f.DBC_PATH)).decode_message(fr.arbitration_id, fr.data)
    assert raw["AngleTarget_rad"] == pytest.approx(d.signals["AngleTarget_rad"])
    for v in (1.234, -0.8, 0.0):
        dd = f.decode(f.drive_command(speed_mps=v, enable=True, counter=14))
        assert isinstance(dd, f.Decoded)
        assert f.drive_speed_mps(dd) == pytest.approx(v, abs=0.0005)


def test_out_of_dbc_range_refuses_to_encode() -> None:
    with pytest.raises(cantools.database.EncodeError):
        f.steering_command(angle_rad=150.0, rate_limit_radps=1.0, enable=True, counter=0)
    with pytest.raises(ValueError):
        f.drive_command(speed_mps=1.0, enable=True, counter=15)


def test_every_single_bit_flip_of_a_protected_frame_is_caught() -> None:
    fr = f.drive_command(speed_mps=2.0, enable=True, counter=3)
    for bit in range(8 * len(fr.data)):
        data = bytearray(fr.data)
        data[bit // 8] ^= 1 << (bit % 8)
        d = f.decode(f.Frame(fr.arbitration_id, bytes(data)))
        assert isinstance(d, f.DecodeFailure) or not d.crc_ok, f"bit {bit} not detected"


def test_data_id_is_in_the_crc() -> None:
    """The same bytes under another protected id fail the check (a frame cannot masquerade as another)."""
    fr = f.steering_command(angle_rad=1.0, rate_limit_radps=1.0, enable=True, counter=0)
    d = f.decode(f.Frame(f.STEER_FB, fr.data))
    assert isinstance(d, f.Decoded) and not d.crc_ok


def test_counter_check() -> None:
    assert f.check_counter(None, 4) == "initial"
    assert f.check_counter(4, 5) == "ok"
    assert f.check_counter(14, 0) == "ok"  # wraps at 15
    assert f.check_counter(4, 4) == "repeated"
    assert f.check_counter(4, 6) == "wrong_sequence"
    assert f.check_counter(4, 6, max_delta=2) == "ok"
    assert f.check_counter(4, 15) == "wrong_sequence"


def test_unknown_and_short_frames_are_failures_not_exceptions() -> None:
    assert isinstance(f.decode(f.Frame(0x123, b"\x00" * 8)), f.DecodeFailure)
    assert isinstance(f.decode(f.Frame(f.STEER_CMD, b"\x00" * 3)), f.DecodeFailure)
