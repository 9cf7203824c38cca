"""Who may say what on a secured team: every message type's signature check, and the
Zenoh access rules (``transport.acl_rules``) read on their own.

The signature check is driven over :data:`messages.SCHEMAS` (a new message type fails
here until it has a row): each type, sealed by the identity that may send it, is
accepted by a node, and each forgery of it is refused for its reason. The access rules
are evaluated as Zenoh evaluates them (default deny; an identity's policies list the
rules that allow it a message, a flow and key expressions), so that each promise of the
rules is a line here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from cases import team_keys
from encircle.runtime.clock import NodeBase, NodeIO
from encircle.runtime.keys import WORLD, Keyring, identity
from encircle.runtime.launch import _publishers
from encircle.runtime.messages import SCHEMAS, WORLD_TYPES, Message, encode, key
from encircle.runtime.transport import acl_rules, key_matches

TEAM = "blue"
#: Vehicles of the team (identities vehicle-1 .. vehicle-4 and the world).
VEHICLES = 4

#: One valid body of each message type, and the vehicle it concerns (the sender, or the
#: receiver of what the world addresses).
BODIES: dict[str, dict[str, Any]] = {
    "hello": {"ready": True},
    "obs": {"pose": [1.0, 2.0, 0.5], "meas": [0.1, 0.2]},
    "state": {"r_vv": [1.0, 2.0], "R": [3.0, 0.0], "u": [0.1, -0.1]},
    "cmd": {"v": 0.2, "omega": -0.1, "u": [0.1, 0.0], "R": [3.0, 0.0]},
    "clock": {"done": False},
}


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return team_keys(tmp_path_factory.mktemp("keys"), TEAM, VEHICLES + 1)


def _genuine(kind: str) -> tuple[str, int, bytes]:
    """A message of ``kind`` about vehicle 2: its key expression, its sender, its JSON."""
    src = 0 if kind in WORLD_TYPES else 2
    dest = 0 if kind == "clock" else 2
    msg = Message(kind, TEAM, src, 1, 1, 1.0, 3, 0.6, BODIES[kind])
    return key(TEAM, kind, dest), src, encode(msg)


def _receiver(keys: Path) -> NodeBase:
    """Vehicle 4, on a secured team (it receives nothing but what it is handed)."""
    return NodeBase(TEAM, 4, NodeIO(net=None, boot=1, log=lambda line: None,  # type: ignore[arg-type]
                                    keyring=Keyring(keys, identity(4))))  # fmt: skip


def test_every_message_type_has_a_row() -> None:
    assert set(BODIES) == set(SCHEMAS)


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_each_message_type_is_accepted_only_as_its_sender_signed_it(kind: str, keys: Path) -> None:
    k, src, payload = _genuine(kind)
    sender = Keyring(keys, identity(src))
    # Another identity of the team: a vehicle for the world's messages, else vehicle 3.
    other = Keyring(keys, identity(3))
    sealed = sender.seal(k, payload)
    # A character of the signature's base64 changed: the bytes it encodes differ.
    mid = len(sealed) - 20
    bad_sig = sealed[:mid] + (b"B" if sealed[mid : mid + 1] != b"B" else b"C") + sealed[mid + 1 :]
    # A data byte of the JSON changed after signing (a number's digit).
    digit = payload.index(b"0.6")
    tampered = sealed[:digit] + b"0.7" + sealed[digit + 3 :]
    forgeries = {
        "unsigned": (k, payload),
        "unauthorized": (k, other.seal(k, payload)),  # another key, the sender's claim
        "signature": (k, tampered),
    }
    if kind in WORLD_TYPES and kind != "clock":
        # The world's message to vehicle 2, replayed on vehicle 1's key: the key is signed.
        forgeries["signature"] = (key(TEAM, kind, 1), sealed)
    node = _receiver(keys)
    msg = node.accept(k, sealed)
    assert msg is not None and msg.type == kind and msg.body == BODIES[kind] and msg.src == src
    assert sum(node.rejected.values()) == 0
    for reason, (where, data) in forgeries.items():
        node = _receiver(keys)
        assert node.accept(where, data) is None, reason
        assert node.rejected[reason] == 1, (reason, dict(node.rejected))
        assert sum(node.rejected.values()) == 1
    node = _receiver(keys)
    assert node.accept(k, tampered) is None and node.rejected["signature"] == 1
    node = _receiver(keys)
    assert node.accept(k, bad_sig) is None and node.rejected["signature"] == 1


# ------------------------------------------------------------------ access rules
def _allowed(acl: dict[str, Any], name: str, message: str, flow: str, key_expr: str) -> bool:
    """Zenoh's decision for a peer whose certificate names ``name``: the default unless a
    rule of one of its policies lists the message, the flow and a matching key."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"] for s in acl["subjects"] if name in s["cert_common_names"]}
    for policy in acl["policies"]:
        if not subjects & set(policy["subjects"]):
            continue
        for rid in policy["rules"]:
            rule = rules[rid]
            if (
                message in rule["messages"]
                and flow in rule["flows"]
                and any(key_matches(p, key_expr) for p in rule["key_exprs"])
            ):
                return bool(rule["permission"] == "allow")
    return bool(acl["default_permission"] == "allow")


@pytest.fixture(scope="module")
def acl() -> dict[str, Any]:
    names = [WORLD] + [identity(i) for i in range(1, VEHICLES + 1)]
    return acl_rules(TEAM, {n: _publishers(TEAM, n) for n in names})


def _put(acl: dict[str, Any], name: str, key_expr: str) -> bool:
    return _allowed(acl, name, "put", "ingress", key_expr)


def test_a_vehicle_puts_on_its_own_keys_only(acl: dict[str, Any]) -> None:
    for i in range(1, VEHICLES + 1):
        me = identity(i)
        for kind in ("hello", "state", "cmd"):
            assert _put(acl, me, key(TEAM, kind, i))
            assert _allowed(acl, me, "liveliness_token", "ingress", key(TEAM, "alive", i))
            for j in range(1, VEHICLES + 1):
                if j != i:
                    assert not _put(acl, me, key(TEAM, kind, j)), (me, kind, j)
                    assert not _allowed(acl, me, "liveliness_token", "ingress",
                                        key(TEAM, "alive", j))  # fmt: skip
        # Nor what the world sends, nor anything with a wildcard, a delete or another team.
        for kind in WORLD_TYPES:
            assert not _put(acl, me, key(TEAM, kind, i))
            assert not _put(acl, me, key(TEAM, kind, 0))
        assert not _put(acl, me, key(TEAM, "state", "*"))
        assert not _allowed(acl, me, "delete", "ingress", key(TEAM, "state", i))
        assert not _put(acl, me, key("red", "state", i))


def test_only_the_worlds_key_puts_the_clock_and_the_observations(acl: dict[str, Any]) -> None:
    names = [WORLD] + [identity(i) for i in range(1, VEHICLES + 1)] + ["camera", "vehicle-9"]
    for name in names:
        assert _put(acl, name, key(TEAM, "clock", 0)) == (name == WORLD), name
        assert _put(acl, name, key(TEAM, "obs", 3)) == (name == WORLD), name
    # The world speaks for no vehicle.
    for kind in ("hello", "state", "cmd"):
        assert not _put(acl, WORLD, key(TEAM, kind, 1))


def test_subscriptions_stay_inside_the_team(acl: dict[str, Any]) -> None:
    for name in [WORLD, identity(1)]:
        for flow in ("ingress", "egress"):
            assert _allowed(acl, name, "declare_subscriber", flow, key(TEAM, "state", 2))
            assert _allowed(acl, name, "declare_subscriber", flow, f"encircle/{TEAM}/**")
            assert not _allowed(acl, name, "declare_subscriber", flow, "encircle/red/state/2")
            assert not _allowed(acl, name, "declare_subscriber", flow, "encircle/**")
            assert not _allowed(acl, name, "declare_subscriber", flow, "@/admin/**")
    # A certificate the rules do not name may not subscribe, nor put anything.
    assert not _allowed(acl, "camera", "declare_subscriber", "ingress", key(TEAM, "state", 2))
    # What a process sends out is limited to the team's keys too.
    assert _allowed(acl, identity(1), "put", "egress", key(TEAM, "state", 1))
    assert not _allowed(acl, identity(1), "put", "egress", "encircle/red/state/1")


def test_the_rules_are_a_configuration_zenoh_takes(acl: dict[str, Any]) -> None:
    zenoh = pytest.importorskip("zenoh")
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(acl))
    assert json.loads(conf.get_json("access_control"))["default_permission"] == "deny"


# ------------------------------------------------------------------ the team's key files
def test_private_keys_are_the_owners_alone_and_certificates_readable(keys: Path) -> None:
    for path in keys.iterdir():
        mode = path.stat().st_mode & 0o777
        if path.suffix == ".key":
            assert mode == 0o600, path.name
        elif path.suffix == ".pem":
            assert mode == 0o644, path.name


def test_certificates_are_valid_now_for_their_stated_time(keys: Path) -> None:
    import datetime

    from cryptography import x509

    from encircle.runtime.keys import VALID_DAYS

    now = datetime.datetime.now(datetime.UTC)
    ca = x509.load_pem_x509_certificate((keys / "ca.pem").read_bytes())
    leaf = x509.load_pem_x509_certificate((keys / "vehicle-2.pem").read_bytes())
    assert VALID_DAYS == 365
    for cert, days in ((ca, 10 * VALID_DAYS), (leaf, VALID_DAYS)):
        # Valid from a few minutes before it was made (clocks of a team differ a little).
        start, end = cert.not_valid_before_utc, cert.not_valid_after_utc
        assert now - datetime.timedelta(minutes=6) < start < now - datetime.timedelta(minutes=4)
        assert abs((end - start) - datetime.timedelta(days=days, minutes=5)).total_seconds() < 60
    usage = ca.extensions.get_extension_for_class(x509.KeyUsage).value
    assert usage.key_cert_sign and usage.crl_sign and usage.digital_signature
    assert not (usage.content_commitment or usage.key_encipherment or usage.data_encipherment)


def test_a_missing_key_names_the_command_that_makes_it(keys: Path) -> None:
    from encircle.errors import ScenarioError

    for name, hint in (("vehicle-9", "--vehicle 9`"), (WORLD, "--world`")):
        missing = keys.parent / f"without-{name}"
        missing.mkdir(exist_ok=True)
        (missing / "ca.pem").write_bytes((keys / "ca.pem").read_bytes())
        with pytest.raises(ScenarioError, match="encircle keys issue") as info:
            Keyring(missing, name)
        assert str(info.value).endswith(hint), str(info.value)
