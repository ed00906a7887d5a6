"""Every zenoh key expression of the stack, declared once, namespaced by vehicle: ``uarr/<vehicle>/...``.

:data:`TOPICS` is the table the README shows (key, message type, rate, publisher, subscribers); a test
keeps the README's table equal to it. Services build their keys from :class:`Keys`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from uarr.shared import messages as m

VEHICLE_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")
PREFIX = "uarr"
# The site's own keys (not one vehicle's): ``uarr/_site/...``. A vehicle id never starts with "_" (VEHICLE_RE),
# so no vehicle's keys can collide with them.
SITE = "_site"
MISSION_ACTIONS = ("load_path", "arm", "start", "pause", "stop", "clear_stop", "set_controller")
PROFILES = ("sim", "sim-can", "vehicle")  # deploy/topology.toml's profiles
SIM = ("sim", "sim-can")  # the simulator's topics
CAN = ("sim-can", "vehicle")  # the CAN bridge's topics


@dataclass(frozen=True, slots=True)
class Topic:
    key: str  # relative to uarr/<vehicle>/ ; "*" stands for one chunk (a service name)
    type: type[m.Message]
    rate: str
    publisher: str
    subscribers: str
    note: str = ""
    kind: str = "pub"  # "pub" | "queryable" | "liveliness"
    profiles: tuple[str, ...] = PROFILES  # the topology profiles in which it is published / served
    # the service ids whose samples subscribers admit (shared/admission.py): () = any, "*" = the key's last chunk
    sources: tuple[str, ...] = ()
    scope: str = "vehicle"  # "vehicle": uarr/<vehicle>/KEY; "site": uarr/_site/KEY (one per site router)

    def pattern(self) -> re.Pattern[str]:
        """The relative keys it stands for: ``*`` and ``<name>`` are one chunk each."""
        parts = re.split(r"(\*|<[^>]+>)", self.key)
        chunks = ("[^/]+" if p == "*" or p.startswith("<") else re.escape(p) for p in parts)
        return re.compile("^" + "".join(chunks) + "$")


TOPICS: tuple[Topic, ...] = (
    Topic(
        "clock",
        m.Clock,
        "per tick (lockstep)",
        "sim",
        "all services",
        "simulated time; absent in real time",
        profiles=("sim",),  # lockstep only; sim-can runs in real time
        sources=("sim",),
    ),
    Topic(
        "clock/done/*",
        m.Done,
        "per tick (lockstep)",
        "sensing, estimator, control",
        "sim, control",
        "lockstep barrier: the service's outputs for the tick are out",
        profiles=("sim",),
        sources=("*",),
    ),
    Topic(
        "sim/truth",
        m.Truth,
        "100 Hz",
        "sim",
        "recorder, viewers",
        "ground truth (simulator only)",
        profiles=SIM,
        sources=("sim",),
    ),
    Topic("sensors/ins", m.Ins, "50 Hz", "sim (vehicle: INS driver)", "sensing", sources=("sim",)),
    Topic("sensors/imu", m.Imu, "100 Hz", "sim (vehicle: IMU driver)", "sensing", sources=("sim",)),
    Topic("sensors/wheels", m.Wheels, "50 Hz", "sim (vehicle: encoders)", "sensing", sources=("sim",)),
    Topic(
        "sensors/articulation",
        m.ArticulationAngle,
        "100 Hz",
        "sim (vehicle: joint encoder)",
        "sensing",
        sources=("sim",),
    ),
    Topic(
        "sensors/steering",
        m.SteeringSensor,
        "100 Hz",
        "sim (vehicle: canbridge)",
        "sensing",
        sources=("sim", "canbridge"),
    ),
    Topic(
        "state",
        m.State,
        "100 Hz",
        "sensing",
        "control (its own; the other rollers' with `site_vehicles`), viewers, recorder",
        sources=("sensing",),
    ),
    Topic(
        "sensing/observer_input",
        m.ObserverInput,
        "100 Hz",
        "sensing",
        "estimator",
        "aligned accelerations a_fx, a_fy, yaw acceleration + state at the IMU stamp",
        sources=("sensing",),
    ),
    Topic("mu", m.MuEstimate, "100 Hz", "estimator", "control, viewers, mapper", sources=("estimator",)),
    Topic(
        "adhesion_map",
        m.SiteAdhesionMap,
        "1 Hz",
        "mapper (the site's)",
        "control (hcc_mu), estimator, viewers",
        "the site adhesion map, fused from every roller's estimates",
        profiles=(),
        sources=("mapper",),
        scope="site",
    ),
    Topic("control/torque", m.TorqueCommand, "100 Hz", "control", "viewers, recorder", sources=("control",)),
    Topic("control/plan", m.Plan, "10 Hz", "control", "viewers", sources=("control",)),
    Topic("control/status", m.ControlStatus, "10 Hz", "control", "viewers, launcher", sources=("control",)),
    Topic(
        "cmd/steering",
        m.SteeringCommand,
        "100 Hz",
        "control",
        "sim / canbridge",
        "real-time priority, express",
        sources=("control",),
    ),
    Topic(
        "cmd/speed",
        m.SpeedCommand,
        "100 Hz",
        "control",
        "sim / canbridge",
        "real-time priority, express",
        sources=("control",),
    ),
    Topic("mission/state", m.MissionState, "1 Hz + on change", "control", "viewers, launcher", sources=("control",)),
    Topic(
        "mission/path",
        m.MissionPath,
        "1 Hz + on load",
        "control",
        "viewers, recorder",
        "the path being followed (mission load_path or the scenario's), vertices every 0.25 m",
        sources=("control",),
    ),
    Topic(
        "mission/<action>",
        m.MissionRequest,
        "on call",
        "operator, launcher",
        "control",
        "queryables: " + ", ".join(MISSION_ACTIONS) + "; reply MissionReply",
        kind="queryable",
    ),
    Topic(
        "can/<channel>",
        m.CanFrame,
        "every CAN frame (STEER_CMD 100 Hz, DRIVE_CMD 50 Hz, feedback, heartbeats)",
        "canbridge, sim (its motor controllers; python-can interface uarr_zenoh)",
        "canbridge, sim, can_logger / can_viewer",
        "the simulated CAN bus (deploy/can/uarr.dbc) between processes; the vehicle uses socketcan on can0",
        profiles=("sim-can",),
    ),
    Topic(
        "canbridge/feedback/*",
        m.MotorFeedback,
        "100 Hz (steering), 50 Hz (drive)",
        "canbridge",
        "sensing, viewers, recorder",
        "decoded motor feedback frames with their E2E verdict and fault bits",
        profiles=CAN,
        sources=("canbridge",),
    ),
    Topic(
        "canbridge/latency",
        m.CommandLatency,
        "1 Hz (while the steering moves)",
        "canbridge",
        "control, recorder",
        "the command path's dead time from the steering motor's echo; control compensates it when fresh",
        profiles=CAN,
        sources=("canbridge",),
    ),
    Topic(
        "canbridge/rearm",
        m.MissionRequest,
        "on call",
        "operator, launcher",
        "canbridge",
        "queryable: re-arm the latched command gate (a reason is required, logged); reply MissionReply",
        kind="queryable",
        profiles=CAN,
    ),
    Topic("health/*", m.Health, "1 Hz", "every service", "launcher, viewers", sources=("*",)),
    Topic(
        "alive/*",
        m.Health,
        "liveliness token",
        "every service",
        "launcher, sim (lockstep start)",
        "presence only (no payload): declared once the service's subscriptions are up",
        kind="liveliness",
    ),
)


@dataclass(frozen=True, slots=True)
class Keys:
    """The key expressions of one vehicle."""

    vehicle: str = "roller1"

    def __post_init__(self) -> None:
        if not VEHICLE_RE.match(self.vehicle):
            raise ValueError(f"vehicle id {self.vehicle!r}: lower-case letters, digits, '-' and '_', 1..32 chars")

    def key(self, rel: str) -> str:
        return f"{PREFIX}/{self.vehicle}/{rel}"

    @property
    def site_map(self) -> str:
        """The site's adhesion map (shared by every vehicle on the site's router)."""
        return f"{PREFIX}/{SITE}/adhesion_map"

    def of(self, vehicle: str) -> Keys:
        """Another vehicle's keys (the site services subscribe to every roller's)."""
        return Keys(vehicle)

    @property
    def all(self) -> str:
        return self.key("**")

    @property
    def clock(self) -> str:
        return self.key("clock")

    def done(self, service: str) -> str:
        return self.key(f"clock/done/{service}")

    @property
    def truth(self) -> str:
        return self.key("sim/truth")

    def sensor(self, name: str) -> str:
        if name not in ("ins", "imu", "wheels", "articulation", "steering"):
            raise ValueError(f"unknown sensor {name!r}")
        return self.key(f"sensors/{name}")

    @property
    def sensors(self) -> str:
        return self.key("sensors/*")

    @property
    def state(self) -> str:
        return self.key("state")

    @property
    def observer_input(self) -> str:
        return self.key("sensing/observer_input")

    @property
    def mu(self) -> str:
        return self.key("mu")

    @property
    def torque(self) -> str:
        return self.key("control/torque")

    @property
    def plan(self) -> str:
        return self.key("control/plan")

    @property
    def control_status(self) -> str:
        return self.key("control/status")

    @property
    def cmd_steering(self) -> str:
        return self.key("cmd/steering")

    @property
    def cmd_speed(self) -> str:
        return self.key("cmd/speed")

    @property
    def mission_state(self) -> str:
        return self.key("mission/state")

    @property
    def mission_path(self) -> str:
        return self.key("mission/path")

    def mission(self, action: str) -> str:
        if action not in MISSION_ACTIONS:
            raise ValueError(f"unknown mission action {action!r}; expected one of {MISSION_ACTIONS}")
        return self.key(f"mission/{action}")

    def alive(self, service: str) -> str:
        return self.key(f"alive/{service}")

    def health(self, service: str) -> str:
        return self.key(f"health/{service}")

    def can(self, channel: str) -> str:
        return self.key(f"can/{channel}")

    def motor_feedback(self, motor: str) -> str:
        if motor not in ("steering", "drive"):
            raise ValueError(f"unknown motor {motor!r}")
        return self.key(f"canbridge/feedback/{motor}")

    @property
    def command_latency(self) -> str:
        return self.key("canbridge/latency")

    @property
    def canbridge_rearm(self) -> str:
        return self.key("canbridge/rearm")

    def relative(self, key: str) -> str:
        """``uarr/<vehicle>/sensors/imu`` -> ``sensors/imu``."""
        head = f"{PREFIX}/{self.vehicle}/"
        return key[len(head) :] if key.startswith(head) else key


SENSOR_TYPES: dict[str, type[m.Message]] = {
    "ins": m.Ins,
    "imu": m.Imu,
    "wheels": m.Wheels,
    "articulation": m.ArticulationAngle,
    "steering": m.SteeringSensor,
}


def topic_of(rel_key: str) -> Topic | None:
    """The topic a relative key (or a subscription's key expression, e.g. ``health/*``) belongs to."""
    for t in TOPICS:
        if t.key == rel_key or t.pattern().match(rel_key):
            return t
    return None


def published_in(profile: str) -> tuple[Topic, ...]:
    """The ``pub`` topics of a topology profile: what an outside client must see under ``uarr up --profile``."""
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; expected one of {PROFILES}")
    return tuple(t for t in TOPICS if t.kind == "pub" and profile in t.profiles)


def readme_table() -> str:
    """The README's topic table (Markdown), generated from :data:`TOPICS`."""
    head = "| key (`uarr/<vehicle>/…`) | type | rate | publisher | subscribers | profiles |"
    rows = [head, "|---|---|---|---|---|---|"]
    for t in TOPICS:
        note = f" — {t.note}" if t.note else ""
        prof = "all" if t.profiles == PROFILES else ", ".join(t.profiles) or "`uarr up --site-map`"
        key = f"`{t.key}`" if t.scope == "vehicle" else f"site: `{PREFIX}/{SITE}/{t.key}`"
        rows.append(f"| {key} | `{m.tag_of(t.type)}`{note} | {t.rate} | {t.publisher} | {t.subscribers} | {prof} |")
    return "\n".join(rows)
