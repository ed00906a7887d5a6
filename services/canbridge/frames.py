"""The roller's CAN frames, from ``deploy/can/uarr.dbc`` only: cantools encodes and decodes every signal (no
hand-packed bits); this module adds the E2E protection of the command and feedback frames. Pure: bytes in,
values out; no python-can, no I/O beyond reading the DBC once.

E2E (AUTOSAR E2E profile 1 style, documented in the DBC's bus comment):

- byte 0: CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF; check value 0x4B for ``b"123456789"``) over
  the data-ID (low byte, high byte) followed by bytes 1..7 of the frame;
- byte 1, bits 0-3: the alive counter, 0..14, +1 per frame, 14 -> 0 (15 is never sent, as in profile 1);
- data-ID: the frame's arbitration id (``DATA_ID``). Profile 1 proper folds the data-ID differently
  (DataIDMode) and inits the CRC with 0x00 ^ 0xFF; here the check is the plain J1850 CRC of the two data-ID
  bytes and the payload, so any J1850 implementation reproduces it.

The CRC is crccheck's ``Crc8SaeJ1850`` (crccheck is maintained and already a dependency of cantools).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cantools
from crccheck.crc import Crc8SaeJ1850

DBC_PATH = Path(__file__).resolve().parents[2] / "deploy" / "can" / "uarr.dbc"

STEER_CMD, DRIVE_CMD, STEER_FB, DRIVE_FB = 0x100, 0x110, 0x180, 0x190
STEER_HB, DRIVE_HB, BRIDGE_HB = 0x701, 0x702, 0x70A
E2E_IDS = frozenset({STEER_CMD, DRIVE_CMD, STEER_FB, DRIVE_FB})
DATA_ID: Mapping[int, int] = {i: i for i in E2E_IDS}
COUNTER_MOD = 15  # alive counter 0..14
DIRECTION_NEUTRAL, DIRECTION_FORWARD, DIRECTION_REVERSE = 0, 1, 2
HB_OPERATIONAL, HB_STOPPED = 5, 4
FAULT_BITS = ("FaultWatchdog", "FaultCrc", "FaultCounter", "FaultRange", "FaultOvercurrent")

E2EStatus = Literal["ok", "initial", "repeated", "wrong_sequence", "crc"]


@dataclass(frozen=True, slots=True)
class Frame:
    """A classic CAN frame (11-bit id), the bytes that go on the bus."""

    arbitration_id: int
    data: bytes


@dataclass(frozen=True, slots=True)
class Decoded:
    """A frame decoded against the DBC: its message name, physical signal values, and for E2E-protected
    frames the counter and whether the CRC matched."""

    name: str
    arbitration_id: int
    signals: Mapping[str, float]
    counter: int | None = None
    crc_ok: bool = True


@dataclass(frozen=True, slots=True)
class DecodeFailure:
    """A frame that is not in the DBC, or whose bytes the DBC cannot decode (wrong length, ...)."""

    arbitration_id: int
    reason: str


@functools.cache
def database(path: str = str(DBC_PATH)) -> cantools.database.can.Database:
    """The DBC (loaded once per path), strict: overlapping signals or bad ranges are load errors."""
    db = cantools.database.load_file(path, strict=True)
    assert isinstance(db, cantools.database.can.Database)
    return db


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, xor-out 0xFF, not reflected (check 0x4B)."""
    return int(Crc8SaeJ1850.calc(data))


def e2e_crc(*, data_id: int, body: bytes) -> int:
    """The E2E CRC of a frame: J1850 over the data-ID (low, high byte) and ``body`` (bytes 1.. of the frame)."""
    return crc8_j1850(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)) + body)


def next_counter(counter: int) -> int:
    return (counter + 1) % COUNTER_MOD


def encode(name: str, signals: Mapping[str, float], *, counter: int = 0) -> Frame:
    """Encode message ``name`` with cantools (strict: a value outside its DBC range raises
    ``cantools.database.EncodeError``; callers pass values their gate has checked). E2E-protected frames get
    ``counter`` and their CRC."""
    msg = database().get_message_by_name(name)
    values: dict[str, float] = dict(signals)
    protected = msg.frame_id in E2E_IDS
    if protected:
        if not 0 <= counter < COUNTER_MOD:
            raise ValueError(f"alive counter {counter} outside 0..{COUNTER_MOD - 1}")
        values["Counter"] = counter
        values["CRC"] = 0
    data = bytes(msg.encode(values, strict=True))
    if protected:
        values["CRC"] = e2e_crc(data_id=DATA_ID[msg.frame_id], body=data[1:])
        data = bytes(msg.encode(values, strict=True))
    return Frame(msg.frame_id, data)


def decode(frame: Frame) -> Decoded | DecodeFailure:
    """Decode ``frame`` against the DBC; for E2E frames also check the CRC (the counter is checked by the
    receiver: :func:`check_counter`)."""
    try:
        msg = database().get_message_by_frame_id(frame.arbitration_id)
    except KeyError:
        return DecodeFailure(frame.arbitration_id, "unknown id")
    if len(frame.data) != msg.length:
        return DecodeFailure(frame.arbitration_id, f"length {len(frame.data)}, expected {msg.length}")
    try:
        raw = msg.decode(frame.data, decode_choices=False, scaling=True)
    except Exception as err:  # cantools raises several types; any is an undecodable frame
        return DecodeFailure(frame.arbitration_id, f"{type(err).__name__}: {err}")
    assert isinstance(raw, dict)
    signals = {k: float(v) for k, v in raw.items()}  # type: ignore[arg-type]
    if msg.frame_id not in E2E_IDS:
        return Decoded(msg.name, msg.frame_id, signals)
    crc_ok = int(signals["CRC"]) == e2e_crc(data_id=DATA_ID[msg.frame_id], body=frame.data[1:])
    return Decoded(msg.name, msg.frame_id, signals, counter=int(signals["Counter"]), crc_ok=crc_ok)


def check_counter(last: int | None, counter: int, *, max_delta: int = 1) -> E2EStatus:
    """The receiver's alive-counter check (profile 1's states): ``initial`` (no reference yet), ``ok``
    (advanced by 1..max_delta), ``repeated`` (same counter: a frozen sender), ``wrong_sequence`` (a jump or
    an out-of-range counter)."""
    if not 0 <= counter < COUNTER_MOD:
        return "wrong_sequence"
    if last is None:
        return "initial"
    delta = (counter - last) % COUNTER_MOD
    if delta == 0:
        return "repeated"
    return "ok" if delta <= max_delta else "wrong_sequence"


def e2e_status(decoded: Decoded, *, last_counter: int | None, max_delta: int = 1) -> E2EStatus:
    """The E2E verdict on one protected frame: ``crc`` first, then the counter check."""
    if not decoded.crc_ok:
        return "crc"
    assert decoded.counter is not None
    return check_counter(last_counter, decoded.counter, max_delta=max_delta)


# --------------------------------------------------------------------------------- the frames by name


def steering_command(*, angle_rad: float, rate_limit_radps: float, enable: bool, counter: int) -> Frame:
    return encode(
        "STEER_CMD",
        {"AngleTarget_rad": angle_rad, "RateLimit_radps": rate_limit_radps, "Enable": int(enable)},
        counter=counter,
    )


def drive_command(*, speed_mps: float, enable: bool, counter: int) -> Frame:
    """Signed speed -> magnitude and direction (neutral at exactly 0)."""
    direction = DIRECTION_NEUTRAL if speed_mps == 0.0 else DIRECTION_FORWARD if speed_mps > 0 else DIRECTION_REVERSE
    return encode(
        "DRIVE_CMD",
        {"SpeedTarget_mps": abs(speed_mps), "Direction": direction, "Enable": int(enable)},
        counter=counter,
    )


def drive_speed_mps(decoded: Decoded) -> float:
    """The signed speed target of a decoded DRIVE_CMD (0 when neutral)."""
    s = decoded.signals
    sign = {DIRECTION_FORWARD: 1.0, DIRECTION_REVERSE: -1.0}.get(int(s["Direction"]), 0.0)
    return sign * s["SpeedTarget_mps"]


def heartbeat(arbitration_id: int, *, state: int, latched: bool = False) -> Frame:
    name = database().get_message_by_frame_id(arbitration_id).name
    values: dict[str, float] = {"State": state}
    if arbitration_id == BRIDGE_HB:
        values["Latched"] = int(latched)
    return encode(name, values)


def faults_of(decoded: Decoded) -> tuple[str, ...]:
    """The fault bits set in a feedback frame (names from the DBC)."""
    return tuple(b for b in FAULT_BITS if decoded.signals.get(b, 0.0))
