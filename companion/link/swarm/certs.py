"""``companion keys``: a swarm's certificate authority and one certificate per drone and operator.

Made with the ``cryptography`` package: ECDSA P-256 keys (PKCS#8 PEM), X.509 v3 certificates
signed by the swarm's own CA, valid from :data:`BACKDATE_DAYS` before they were made (a board
without a real-time clock boots at an old time) to :data:`VALID_DAYS` after. Each leaf
certificate's common name is its identity on the swarm link — ``drone-<id>``, the operator's
or the router's name — which Zenoh's access control matches (README "Security"); its
organisational unit says which of the three it is (:data:`ROLES`). :func:`identity_problem`
checks a certificate against the identity a process takes, before anything connects. Leaves
serve both ends of a TLS link (drones listen and dial), so they carry serverAuth and
clientAuth, and ``localhost``/``127.0.0.1`` as names for loopback rehearsals (field links
verify the chain and the name in the certificate, not the address). Private keys are written
``0600`` in a ``0700`` folder; the CA's key signs nothing after this command and should stay
on the operator's laptop, never on a drone.

Layout of ``--out DIR``::

    ca.pem  ca.key                      the swarm's CA (ca.key: keep it off the drones)
    drone-<id>.pem  drone-<id>.key      one pair per drone: copy ca.pem + its pair onto it
    <operator>.pem  <operator>.key      one pair per operator (default: operator)
    <router>.pem  <router>.key          one pair per Zenoh router (``--routers``, none by default):
                                        copy ca.pem + its pair onto the ground station
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from collections.abc import Iterable
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from companion.errors import ConfigError

VALID_DAYS = 825
#: Certificates are valid from this many days before they were made: a companion computer
#: without a real-time clock boots at the time it last saved (fake-hwclock) or at its system's
#: build date, and TLS refuses a certificate that is not valid yet by the local clock.
BACKDATE_DAYS = 730
CA_NAME = "swarm-ca"
#: The organisational unit of each kind of leaf certificate.
ROLES = ("drone", "operator", "router")


def drone_name(drone_id: int) -> str:
    """The certificate common name of drone ``drone_id``."""
    return f"drone-{drone_id}"


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _name(cn: str, swarm: str, role: str | None = None) -> x509.Name:
    unit = [x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role)] if role else []
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, swarm), *unit,
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _builder(subject: x509.Name, issuer: x509.Name, key: ec.EllipticCurvePrivateKey
             ) -> x509.CertificateBuilder:
    now = dt.datetime.now(dt.timezone.utc)  # not datetime.UTC: that needs Python 3.11
    return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(days=BACKDATE_DAYS))
            .not_valid_after(now + dt.timedelta(days=VALID_DAYS)))


def make_ca(swarm: str) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = _key()
    name = _name(CA_NAME, swarm)
    cert = (_builder(name, name, key)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                         crl_sign=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_leaf(cn: str, swarm: str, ca_key: ec.EllipticCurvePrivateKey,
              ca_cert: x509.Certificate, role: str = "drone"
              ) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = _key()
    san = x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.DNSName(cn),
                                       x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    cert = (_builder(_name(cn, swarm, role), ca_cert.subject, key)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_encipherment=False,
                                         key_cert_sign=False, crl_sign=False,
                                         content_commitment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(san, critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def _write(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, mode)  # also when the file was there before with other bits


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def write_swarm_keys(out: Path, swarm: str, drone_ids: Iterable[int],
                     operators: Iterable[str], routers: Iterable[str] = ()) -> list[Path]:
    """Make the CA and every leaf in ``out`` (created ``0700``); the paths written."""
    roles = ([(drone_name(i), "drone") for i in drone_ids] + [(n, "operator") for n in operators]
             + [(n, "router") for n in routers])
    names = [cn for cn, _ in roles]
    if len(set(names)) != len(names):
        raise ConfigError("--operators", "an operator or router name repeats or clashes with "
                          "another certificate's")
    try:
        out.mkdir(parents=True, exist_ok=True)
        os.chmod(out, 0o700)
    except OSError as exc:
        raise ConfigError("--out", f"cannot create {out}: {exc.strerror or exc}") from None
    ca_key, ca_cert = make_ca(swarm)
    written = [out / "ca.pem", out / "ca.key"]
    _write(written[0], _pem_cert(ca_cert), 0o644)
    _write(written[1], _pem_key(ca_key), 0o600)
    for cn, role in roles:
        key, cert = make_leaf(cn, swarm, ca_key, ca_cert, role)
        _write(out / f"{cn}.pem", _pem_cert(cert), 0o644)
        _write(out / f"{cn}.key", _pem_key(key), 0o600)
        written += [out / f"{cn}.pem", out / f"{cn}.key"]
    return written


def common_name(cert_pem: bytes) -> str:
    """The common name of a PEM certificate (what access control matches)."""
    return _attr(x509.load_pem_x509_certificate(cert_pem), NameOID.COMMON_NAME)


def _attr(cert: x509.Certificate, oid: x509.ObjectIdentifier) -> str:
    attrs = cert.subject.get_attributes_for_oid(oid)
    return str(attrs[0].value) if attrs else ""


def _a(word: str) -> str:
    return "an" if word[:1] in ("a", "e", "i", "o", "u") else "a"


def _stamp(t: dt.datetime) -> str:
    return t.strftime("%Y-%m-%d %H:%M UTC")


def _load(path: Path) -> x509.Certificate | str:
    try:
        return x509.load_pem_x509_certificate(path.read_bytes())
    except (OSError, ValueError) as exc:
        return f"{path.name} is not a readable PEM certificate ({exc})"


def _dates(cert: x509.Certificate, name: str, now: dt.datetime) -> str | None:
    """Why ``cert`` is not valid at ``now`` by this computer's clock, or ``None``."""
    start, end = cert.not_valid_before_utc, cert.not_valid_after_utc
    if now < start:
        return (f"{name} is not valid yet by this computer's clock: the clock says {_stamp(now)}, "
                f"the certificate is valid from {_stamp(start)} (set the clock: "
                "timedatectl, NTP or GPS time)")
    if now > end:
        return (f"{name} expired on {_stamp(end)} by this computer's clock ({_stamp(now)}): "
                "re-issue the swarm's keys with 'companion keys'")
    return None


def identity_problem(keys: Path, cn: str, now: dt.datetime, role: str | None = None
                     ) -> str | None:
    """Why ``keys/<cn>.pem`` (with ``<cn>.key`` and ``ca.pem``) cannot be identity ``cn``, in
    one line, or ``None``: it must name ``cn``, be a ``role`` certificate if it is marked (a
    router's must be), be signed by ``ca.pem``, match its key, and it and the CA must be valid
    at ``now`` (this computer's clock, UTC)."""
    ca, cert = _load(keys / "ca.pem"), _load(keys / f"{cn}.pem")
    for loaded in (ca, cert):
        if isinstance(loaded, str):
            return loaded
    assert isinstance(ca, x509.Certificate) and isinstance(cert, x509.Certificate)
    named = _attr(cert, NameOID.COMMON_NAME)
    if named != cn:
        return (f"{cn}.pem is the certificate of {named or 'nobody'}, not of {cn}: copy {cn}.pem "
                f"and {cn}.key from the folder 'companion keys' wrote")
    unit = _attr(cert, NameOID.ORGANIZATIONAL_UNIT_NAME)
    # unmarked: keys older than the mark, whose names alone say a drone's or an operator's
    if role is not None and unit != role and (unit or role == "router"):
        kind = unit or "unmarked"
        return (f"{cn}.pem is {_a(kind)} {kind} certificate, not {_a(role)} {role}'s (make "
                f"one with 'companion keys --{role}s {cn}')")
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        return (f"{cn}.pem is not signed by ca.pem: the two come from different runs of "
                "'companion keys' (copy both from one)")
    try:
        key = serialization.load_pem_private_key((keys / f"{cn}.key").read_bytes(), None)
    except (OSError, ValueError, TypeError) as exc:
        return f"{cn}.key is not a readable private key ({exc})"
    if key.public_key() != cert.public_key():
        return (f"{cn}.key is not the key of {cn}.pem (copy the pair from one run of "
                "'companion keys')")
    return _dates(ca, "ca.pem", now) or _dates(cert, f"{cn}.pem", now)


def loose_keys(keys: Path, names: Iterable[str]) -> list[str]:
    """The private keys among ``names`` in ``keys`` that others than their owner may read."""
    loose = []
    for name in names:
        try:
            mode = (keys / name).stat().st_mode
        except OSError:
            continue
        if mode & 0o077:
            loose.append(f"{name} (mode {mode & 0o777:04o})")
    return loose
