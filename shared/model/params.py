"""The roller's parameter set: one typed file (``roller_22t.toml``), every value with its source.

The sections mirror the plant's parts. Angles are given in degrees in the file (``*_deg``, ``*_dps``) and
exposed in radians by properties; everything else is SI. Cross-field checks (geometry that must close,
valve stops that must be ordered) run at load time, so a bad file fails with the field that is wrong.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Annotated

import msgspec
from msgspec import Meta

from uarr.shared.config import load_toml

Pos = Annotated[float, Meta(gt=0.0)]
NonNeg = Annotated[float, Meta(ge=0.0)]

DEFAULT_FILE = Path(__file__).with_name("roller_22t.toml")


class _Section(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class Body(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    mass_front_kg: Pos
    mass_rear_kg: Pos
    joint_to_drum_m: Pos
    joint_to_rear_axle_m: Pos
    lf2_m: Pos
    lr2_m: Pos
    iz_front_kgm2: Pos
    iz_rear_kgm2: Pos
    half_track_m: Pos
    drum_radius_m: Pos
    drum_width_m: Pos
    wheel_radius_m: Pos
    gravity_mps2: Pos = 9.81

    def __post_init__(self) -> None:
        if self.lf2_m >= self.joint_to_drum_m:
            raise ValueError(f"lf2_m: must be < joint_to_drum_m = {self.joint_to_drum_m} (CG_f lies between F and J)")
        if self.lr2_m >= self.joint_to_rear_axle_m:
            raise ValueError(f"lr2_m: must be < joint_to_rear_axle_m = {self.joint_to_rear_axle_m}")

    @property
    def lf1_m(self) -> float:
        """CG_f to the drum contact F, which lies ahead of CG_f (E6)."""
        return self.joint_to_drum_m - self.lf2_m

    @property
    def lr1_m(self) -> float:
        """CG_r to the rear axle, which lies behind CG_r."""
        return self.joint_to_rear_axle_m - self.lr2_m


class Tyre(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    cy_front: Pos
    cx_front: Pos
    cy_rear: Pos
    cx_rear: Pos
    mu_nominal: Pos
    rolling_resistance_front: NonNeg
    rolling_resistance_rear: NonNeg
    slip_speed_floor_mps: Pos
    sign_speed_mps: Pos
    diff_speed_floor_mps: Pos


class Hydraulics(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    cylinder_lever_m: Pos
    bore_m: Pos
    rod_m: Pos
    stroke_m: Pos
    supply_pa: Pos
    return_pa: NonNeg
    bulk_modulus_pa: Pos
    total_volume_m3: Pos
    oil_density_kgpm3: Pos
    discharge_coeff: Pos
    leak_internal_m3pspa: NonNeg
    leak_motor_m3pspa: NonNeg
    motor_displacement_m3: Pos
    valve_stop_deg: Pos
    valve_deadband_deg: NonNeg
    valve_area_max_m2: Pos
    priority_flow_m3ps: Pos
    laminar_dp_pa: Pos
    relief_gain_m3pspa: Pos
    sleeve_drag_gain_1ps: Pos

    def __post_init__(self) -> None:
        if self.rod_m >= self.bore_m:
            raise ValueError(f"rod_m: must be < bore_m = {self.bore_m}")
        if self.valve_deadband_deg >= self.valve_stop_deg:
            raise ValueError(f"valve_deadband_deg: must be < valve_stop_deg = {self.valve_stop_deg}")
        if self.return_pa >= self.supply_pa:
            raise ValueError(f"return_pa: must be < supply_pa = {self.supply_pa}")

    @property
    def area_cap_m2(self) -> float:
        """A1, the rodless (cap) chamber."""
        return math.pi / 4.0 * self.bore_m**2

    @property
    def area_rod_m2(self) -> float:
        """A2, the annulus (rod) chamber."""
        return math.pi / 4.0 * (self.bore_m**2 - self.rod_m**2)

    @property
    def area_eff_m2(self) -> float:
        """A_e = A1 + A2: line 3 feeds the left cap and the right rod chamber (E3)."""
        return self.area_cap_m2 + self.area_rod_m2

    @property
    def pressure_max_pa(self) -> float:
        """The largest load pressure the supply can hold, P_s - P_T."""
        return self.supply_pa - self.return_pa

    @property
    def torque_capacity_nm(self) -> float:
        """Cylinder torque at delta = 0, a (A1 + A2)(P_s - P_T) = 35.9 kNm (E19); times cos(delta) elsewhere."""
        return self.cylinder_lever_m * self.area_eff_m2 * self.pressure_max_pa


class S1(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pressure_scale_deg: Pos
    pressure_lag_s: Pos
    flow_limit_damping_nmspr: Pos
    rate_limit_dps: Pos


class Joint(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    articulation_max_deg: Pos
    viscous_damping_nmsprad: NonNeg
    bumper_start_deg: Pos
    bumper_stiffness_nmprad2: Pos
    bumper_damping_nmsprad: NonNeg

    def __post_init__(self) -> None:
        if self.bumper_start_deg >= self.articulation_max_deg:
            raise ValueError(f"bumper_start_deg: must be < articulation_max_deg = {self.articulation_max_deg}")


class SteeringMotor(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    rate_max_dps: Pos
    accel_max_dps2: Pos
    lag_s: Pos
    position_gain_1ps: Pos
    angle_max_deg: Pos


class Drive(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    lag_s: Pos
    accel_max_mps2: Pos
    speed_max_mps: Pos


class VehicleParams(_Section, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """All of the roller's parameters (see ``roller_22t.toml`` for the source of each value)."""

    body: Body
    tyre: Tyre
    hydraulics: Hydraulics
    s1: S1
    joint: Joint
    steering_motor: SteeringMotor
    drive: Drive

    def replace(self, **sections: object) -> VehicleParams:
        """A copy with whole sections replaced (``params.replace(body=msgspec.structs.replace(...))``)."""
        return msgspec.structs.replace(self, **sections)


def load_params(file: str | os.PathLike[str] = DEFAULT_FILE) -> VehicleParams:
    """Load and validate a parameter file; a bad file raises ConfigError naming the file and field."""
    return load_toml(file, VehicleParams)


def default_params() -> VehicleParams:
    """The shipped parameter set of the 22 t roller."""
    return load_params(DEFAULT_FILE)
