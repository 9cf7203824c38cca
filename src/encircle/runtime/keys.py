"""A team's keys: a certificate authority, one certificate per process, message signatures.

``encircle keys init DIR`` makes the team's certificate authority
(``ca.pem``, and ``ca.key``, which signs certificates and should then be
kept offline); ``encircle keys issue DIR --world`` or ``--vehicle I`` makes
one process's key pair and certificate (``world.key``/``world.pem``,
``vehicle-I.key``/``vehicle-I.pem``). The identity is the certificate's
common name; its subject alternative names are the host names and addresses
the process serves (``localhost`` and ``127.0.0.1`` unless told otherwise),
which Zenoh checks when a peer connects over TLS.

The same key serves twice: Zenoh uses it for mutual TLS (who may join the
team), and :class:`Keyring` for per-message signatures (who may say what):
Zenoh does not tell the application which peer a sample came from, so every
message carries its sender's identity and an ECDSA P-256 signature over its
key expression and JSON, verified against the sender's certificate.
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ScenarioError

if TYPE_CHECKING:
    from cryptography.hazmat.primitives.asymmetric.ec import EllipticCurvePrivateKey
    from cryptography.x509 import Certificate, Name

__all__ = [
    "WORLD",
    "Keyring",
    "identity",
    "init_team",
    "issue",
    "vehicle_of",
]

#: The world's identity (common name of its certificate).
WORLD = "world"
#: Hosts every certificate serves unless told otherwise (the loopback deployment).
LOCAL_HOSTS = ("localhost", "127.0.0.1", "::1")
#: Validity of issued certificates, days.
VALID_DAYS = 365
_SIG_SEP = b"\n"


def identity(src: int) -> str:
    """The identity of sender ``src`` (0: the world, else ``vehicle-<src>``)."""
    return WORLD if src == 0 else f"vehicle-{src}"


def vehicle_of(name: str) -> int | None:
    """The vehicle number of identity ``name`` (``None`` for the world or anything else)."""
    head, _, num = name.partition("-")
    return int(num) if head == "vehicle" and num.isdigit() and int(num) >= 1 else None


def _crypto() -> None:
    """Fail with one line when the optional ``cryptography`` package is missing."""
    try:
        import cryptography  # noqa: F401
    except ImportError:
        raise ScenarioError(
            "--keys", "the cryptography package is missing; install the 'runtime' extra"
        ) from None


def _write(path: Path, data: bytes, private: bool) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
    except FileExistsError:
        raise ScenarioError(
            "keys", f"{str(path)!r} exists already; refusing to overwrite it"
        ) from None
    except OSError as exc:
        raise ScenarioError("keys", f"cannot write {str(path)!r}: {exc.strerror}") from None
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _name(common_name: str, team: str) -> Name:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"encircle team {team}"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def init_team(directory: str | Path, team: str = "default") -> Path:
    """Make a team's certificate authority in ``directory``; return ``ca.pem``'s path."""
    _crypto()
    from cryptography import x509 as x
    from cryptography.hazmat.primitives import hashes as h
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric import ec as e

    from .messages import valid_team

    if not valid_team(team):
        raise ScenarioError("--team", f"got {team!r}, expected 1-64 letters, digits, '-' or '_'")
    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenarioError("DIR", f"cannot make directory {str(d)!r}: {exc.strerror}") from None
    key = e.generate_private_key(e.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    name = _name(f"encircle {team} CA", team)
    cert = (
        x.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=10 * VALID_DAYS))
        .add_extension(x.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, h.SHA256())
    )
    _write(d / "ca.key", _private_pem(key), private=True)
    _write(d / "ca.pem", cert.public_bytes(ser.Encoding.PEM), private=False)
    return d / "ca.pem"


def _private_pem(key: EllipticCurvePrivateKey) -> bytes:
    from cryptography.hazmat.primitives import serialization as s

    return key.private_bytes(s.Encoding.PEM, s.PrivateFormat.PKCS8, s.NoEncryption())


def issue(directory: str | Path, name: str, hosts: Iterable[str] = LOCAL_HOSTS) -> Path:
    """Issue the key pair and certificate of identity ``name`` with the team's authority.

    Parameters
    ----------
    directory : path
        Holds ``ca.key`` and ``ca.pem`` (from :func:`init_team`).
    name : str
        ``"world"`` or ``"vehicle-<i>"``.
    hosts : iterable of str
        Host names and IP addresses the process serves (subject alternative names).

    Returns
    -------
    Path
        The certificate (``<name>.pem``; the key is ``<name>.key``, mode 0600).
    """
    _crypto()
    from cryptography import x509 as x
    from cryptography.hazmat.primitives import hashes as h
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric import ec as e
    from cryptography.x509.oid import ExtendedKeyUsageOID

    if name != WORLD and vehicle_of(name) is None:
        raise ScenarioError("identity", f"got {name!r}, expected 'world' or 'vehicle-<i>'")
    d = Path(directory)
    ca_cert, ca_key = _load_ca(d)
    sans: list[x.GeneralName] = []
    for host in hosts:
        try:
            sans.append(x.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x.DNSName(host))
    key = e.generate_private_key(e.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    team = ca_cert.subject.get_attributes_for_oid(x.oid.NameOID.ORGANIZATION_NAME)
    cert = (
        x.CertificateBuilder()
        .subject_name(
            x.Name(
                [*team, x.NameAttribute(x.oid.NameOID.COMMON_NAME, name)]  # same organisation
            )
        )
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x.SubjectAlternativeName(sans), critical=False)
        .add_extension(
            x.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(
            x.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, h.SHA256())
    )
    _write(d / f"{name}.key", _private_pem(key), private=True)
    _write(d / f"{name}.pem", cert.public_bytes(ser.Encoding.PEM), private=False)
    return d / f"{name}.pem"


def _load_ca(d: Path) -> tuple[Certificate, EllipticCurvePrivateKey]:
    from cryptography import x509 as x
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric import ec

    try:
        cert = x.load_pem_x509_certificate((d / "ca.pem").read_bytes())
        key = ser.load_pem_private_key((d / "ca.key").read_bytes(), password=None)
    except OSError as exc:
        raise ScenarioError(
            "keys", f"no team authority in {str(d)!r} ({exc.strerror}); run `encircle keys init`"
        ) from None
    except ValueError as exc:
        raise ScenarioError("keys", f"unreadable team authority in {str(d)!r}: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise ScenarioError("keys", f"{str(d / 'ca.key')!r} is not an ECDSA key")
    return cert, key


@dataclass(frozen=True)
class TlsFiles:
    """The files Zenoh's TLS link needs for one identity."""

    ca: Path
    key: Path
    cert: Path


class Keyring:
    """One process's signing key and the team's verified public keys.

    Every ``*.pem`` certificate in the directory that the team authority
    issued is loaded, by common name; the others (and ``ca.pem``) are ignored.

    Parameters
    ----------
    directory : path
    me : str
        This process's identity; its ``.key`` must be present.
    """

    def __init__(self, directory: str | Path, me: str) -> None:
        _crypto()
        from cryptography import x509 as x
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives import serialization as ser
        from cryptography.hazmat.primitives.asymmetric import ec as e

        d = Path(directory)
        self.directory = d
        self.me = me
        try:
            ca = x.load_pem_x509_certificate((d / "ca.pem").read_bytes())
            key = ser.load_pem_private_key((d / f"{me}.key").read_bytes(), password=None)
        except OSError as exc:
            raise ScenarioError(
                "--keys",
                f"cannot read {exc.filename!r} ({exc.strerror}); make it with "
                f"`encircle keys init {d}` and `encircle keys issue {d} "
                + ("--world`" if me == WORLD else f"--vehicle {vehicle_of(me)}`"),
            ) from None
        except ValueError as exc:
            raise ScenarioError("--keys", f"unreadable key in {str(d)!r}: {exc}") from None
        if not isinstance(key, e.EllipticCurvePrivateKey):
            raise ScenarioError("--keys", f"{me}.key is not an ECDSA key")
        self._key = key
        self._ec = e
        self._bad = InvalidSignature
        self._public: dict[str, object] = {}
        now = datetime.datetime.now(datetime.UTC)
        for path in sorted(d.glob("*.pem")):
            if path.name == "ca.pem":
                continue
            try:
                cert = x.load_pem_x509_certificate(path.read_bytes())
                cert.verify_directly_issued_by(ca)
            except (ValueError, TypeError, InvalidSignature):
                continue  # not one of this team's certificates
            if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
                continue
            names = cert.subject.get_attributes_for_oid(x.oid.NameOID.COMMON_NAME)
            if names:
                self._public[str(names[0].value)] = cert.public_key()
        if me not in self._public:
            raise ScenarioError(
                "--keys", f"no valid certificate {me}.pem from the team authority in {str(d)!r}"
            )
        self.tls = TlsFiles(d / "ca.pem", d / f"{me}.key", d / f"{me}.pem")

    @property
    def identities(self) -> frozenset[str]:
        """The identities whose certificates were verified."""
        return frozenset(self._public)

    def seal(self, key_expr: str, payload: bytes) -> bytes:
        """``payload``, a newline, our identity, a space and the signature (base64)."""
        from cryptography.hazmat.primitives import hashes

        sig = self._key.sign(_signed(key_expr, payload), self._ec.ECDSA(hashes.SHA256()))
        return payload + _SIG_SEP + self.me.encode() + b" " + base64.b64encode(sig)

    def open(self, key_expr: str, sealed: bytes, expected: str) -> bytes:
        """The JSON of a sealed message signed by ``expected``.

        Raises
        ------
        ValueError
            With the reason: ``"unsigned"``, ``"unauthorized"`` (signed by
            another identity) or ``"signature"`` (does not verify).
        """
        from cryptography.hazmat.primitives import hashes

        payload, sep, trailer = sealed.rpartition(_SIG_SEP)
        if not sep:
            raise ValueError("unsigned")
        signer, _, sig = trailer.partition(b" ")
        if signer.decode(errors="replace") != expected:
            raise ValueError("unauthorized")
        public = self._public.get(expected)
        if public is None:
            raise ValueError("unauthorized")
        try:
            raw = base64.b64decode(sig, validate=True)
            public.verify(raw, _signed(key_expr, payload), self._ec.ECDSA(hashes.SHA256()))  # type: ignore[attr-defined]
        except (ValueError, self._bad):
            raise ValueError("signature") from None
        return payload


def split_signed(sealed: bytes) -> bytes:
    """The JSON part of a possibly sealed message (for reading its claims)."""
    payload, sep, _ = sealed.rpartition(_SIG_SEP)
    return payload if sep else sealed


def _signed(key_expr: str, payload: bytes) -> bytes:
    # The key expression is signed too, so that a message cannot be replayed on another key.
    return key_expr.encode() + b"\x00" + payload
