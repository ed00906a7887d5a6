"""The site router's config as shipped (``deploy/zenoh/router.json5``) under a real zenoh router on loopback,
with a throw-away site CA (trustme): mutual TLS and user/password for remote viewers, the access-control
list (viewers only subscribe; only the control host puts on ``cmd/**`` and answers ``mission/**``), and a
viewer joining with the shipped client template (``deploy/zenoh/viewer-client.json5``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import trustme
import zenoh

from uarr.deploy.harness import free_port
from uarr.shared.bus import BusConfig, zenoh_config
from uarr.shared.codec import encode
from uarr.shared.messages import AnyMessage, MissionReply, State
from uarr.shared.topics import Keys
from uarr.viewer.feed import Feed

ZENOH_DIR = Path(__file__).with_name("zenoh")
USERS = {"control": "pw-control", "vehicle": "pw-vehicle", "viewer-office": "pw-viewer"}
KEYS = Keys("roller1")


@dataclass
class Site:
    tmp: Path
    tcp: str  # the vehicle's loopback endpoint
    tls: str  # the site network's TLS endpoint
    ca: Path
    router: zenoh.Session

    def client(self, user: str, password: str, *, tls: bool = False, cert: bool = True) -> zenoh.Session:
        cfg = zenoh_config(BusConfig(mode="client", connect=(self.tls if tls else self.tcp,)))
        cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
        if tls:
            link = {"root_ca_certificate": str(self.ca)}
            if cert:
                link |= {"enable_mtls": True, "connect_private_key": str(self.tmp / "viewer.key"),
                         "connect_certificate": str(self.tmp / "viewer.crt")}  # fmt: skip
            cfg.insert_json5("transport/link/tls", json.dumps(link))
        return zenoh.open(cfg)

    def viewer_config(self, *, password: str) -> Path:
        """The shipped viewer template with this site's certificate paths and the viewer's password."""
        text = (ZENOH_DIR / "viewer-client.json5").read_text()
        paths = {"/etc/uarr/tls/site-ca.crt": self.ca, "/etc/uarr/tls/viewer.key": self.tmp / "viewer.key",
                 "/etc/uarr/tls/viewer.crt": self.tmp / "viewer.crt"}  # fmt: skip
        for shipped, here in paths.items():
            assert shipped in text, shipped
            text = text.replace(shipped, str(here))
        text = text.replace('password: "CHANGE-ME"', f'password: "{password}"')
        out = self.tmp / f"viewer-{password}.json5"
        out.write_text(text)
        return out


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Site]:
    tmp = tmp_path_factory.mktemp("site")
    ca = trustme.CA()
    server = ca.issue_cert("localhost", "127.0.0.1")
    viewer = ca.issue_cert("viewer-office")
    ca.cert_pem.write_to_path(str(tmp / "site-ca.crt"))
    server.private_key_pem.write_to_path(str(tmp / "router.key"))
    server.cert_chain_pems[0].write_to_path(str(tmp / "router.crt"))
    viewer.private_key_pem.write_to_path(str(tmp / "viewer.key"))
    viewer.cert_chain_pems[0].write_to_path(str(tmp / "viewer.crt"))
    (tmp / "users.txt").write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    tcp, tls = f"tcp/127.0.0.1:{free_port()}", f"tls/localhost:{free_port()}"
    cfg = zenoh.Config.from_file(str(ZENOH_DIR / "router.json5"))  # the shipped file: zenoh's schema accepts it
    cfg.insert_json5("listen/endpoints", json.dumps([tcp, tls.replace("localhost", "127.0.0.1")]))
    for name in ("listen_private_key", "listen_certificate", "root_ca_certificate"):
        shipped = json.loads(cfg.get_json(f"transport/link/tls/{name}"))
        cfg.insert_json5(f"transport/link/tls/{name}", json.dumps(str(tmp / Path(shipped).name)))
    cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(tmp / "users.txt")))
    router = zenoh.open(cfg)
    yield Site(tmp, tcp, tls, tmp / "site-ca.crt", router)
    router.close()  # type: ignore[no-untyped-call]


def _state(seq: int) -> bytes:
    return encode(State(stamp_ns=seq + 1, source="sensing", seq=seq, x_m=0.0, y_m=0.0, yaw_rad=0.0, delta_rad=0.0,
                        vx_mps=1.0, vy_mps=0.0, yaw_rate_radps=0.0, delta_rate_radps=0.0))  # fmt: skip


def test_the_shipped_config_keeps_multicast_off_and_the_acl_default_deny() -> None:
    cfg = zenoh.Config.from_file(str(ZENOH_DIR / "router.json5"))
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("access_control/enabled")) is True
    assert json.loads(cfg.get_json("access_control/default_permission")) == "deny"
    assert json.loads(cfg.get_json("transport/link/tls/enable_mtls")) is True
    for name in ("viewer-client.json5", "service-client.json5"):
        c = zenoh.Config.from_file(str(ZENOH_DIR / name))
        assert json.loads(c.get_json("scouting/multicast/enabled")) is False, name


def test_a_remote_viewer_joins_over_mutual_tls_and_receives_telemetry(site: Site) -> None:
    vehicle = site.client("vehicle", USERS["vehicle"])
    got: list[tuple[str, AnyMessage]] = []
    conf = site.viewer_config(password=USERS["viewer-office"])
    feed = Feed(site.tls, lambda k, m: got.append((k, m)), zenoh_config_file=str(conf), periods_s={"state": 0.0})
    feed.start(timeout_s=10.0)
    try:
        pub = vehicle.declare_publisher(KEYS.state)
        deadline = time.monotonic() + 10.0
        seq = 0
        while not got and time.monotonic() < deadline:
            pub.put(_state(seq))
            seq += 1
            time.sleep(0.05)
    finally:
        feed.stop()
        vehicle.close()  # type: ignore[no-untyped-call]
    assert got and got[0][0] == "state" and isinstance(got[0][1], State)


@pytest.mark.parametrize(("password", "cert"), [("wrong", True), ("pw-viewer", False)], ids=["bad-password", "no-cert"])
def test_a_viewer_without_its_credentials_is_refused(site: Site, password: str, cert: bool) -> None:
    with pytest.raises(zenoh.ZError):
        site.client("viewer-office", password, tls=True, cert=cert)


def test_only_the_control_host_commands_and_answers_missions(site: Site) -> None:
    control = site.client("control", USERS["control"])
    vehicle = site.client("vehicle", USERS["vehicle"])
    viewer = site.client("viewer-office", USERS["viewer-office"], tls=True)
    seen: list[str] = []
    sub = vehicle.declare_subscriber(KEYS.key("cmd/**"), lambda s: seen.append(s.payload.to_bytes().decode()))

    def answer(query: zenoh.Query) -> None:
        query.reply(query.key_expr, encode(MissionReply(stamp_ns=0, source="control", seq=0, ok=True, action="arm",
                                                        mode="armed")))  # fmt: skip

    queryable = control.declare_queryable(KEYS.key("mission/arm"), answer)
    try:
        time.sleep(0.5)  # declarations propagated through the router
        for _ in range(5):
            viewer.put(KEYS.key("cmd/steering"), b"viewer")
            control.put(KEYS.key("cmd/steering"), b"control")
            time.sleep(0.05)
        time.sleep(0.3)
        from_control = [r for r in control.get(KEYS.key("mission/arm"), timeout=2.0) if r.ok is not None]
        from_viewer = [r for r in viewer.get(KEYS.key("mission/arm"), timeout=2.0) if r.ok is not None]
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]
        queryable.undeclare()  # type: ignore[no-untyped-call]
        for s in (viewer, vehicle, control):
            s.close()  # type: ignore[no-untyped-call]
    assert "control" in seen, "the control host's command did not reach the vehicle"
    assert "viewer" not in seen, "a viewer's put on cmd/** went through"
    assert from_control, "the control host's own mission call got no reply"
    assert not from_viewer, "a viewer called a mission queryable"
