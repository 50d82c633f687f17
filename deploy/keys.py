"""Identities of a secure run: a CA and one ECDSA P-256 key and certificate per process role.

`make_keys(DIR, N)` writes DIR/ca.crt and DIR/ca.key, and DIR/<role>.crt and DIR/<role>.key for every
role of common.security.roles(N) (sim, robot-0..N-1, launcher, router): common name = role, signed by
the CA, valid for client and server authentication. Private keys are written 0600 (PKCS#8 PEM),
certificates 0644; an existing set is not overwritten unless force is given. `write_router_config`
adds DIR/router.json5, the Zenoh router's configuration for a client-mode run (TLS + access control).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from fovguard.common.config import ConfigError
from fovguard.common.keys import Keys
from fovguard.common.security import CA_CERT, ROUTER, Identity, load_identity, roles, router_config

CA_KEY = "ca.key"
ROUTER_CONFIG = "router.json5"


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fovguard"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write data with the given permissions from the first byte on (O_CREAT mode, then chmod past the umask)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.fchmod(fd, mode)
        os.write(fd, data)
    finally:
        os.close(fd)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _issue(cn: str, ca_key: ec.EllipticCurvePrivateKey, ca_name: x509.Name, days: int) -> tuple[bytes, bytes]:
    """(key PEM, certificate PEM) of role cn; subjectAltName DNS:cn, localhost and 127.0.0.1 (names are not
    verified on connect, see common/security.py, but a standard verifier accepts them on loopback)."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.timezone.utc)
    san = x509.SubjectAlternativeName([x509.DNSName(cn), x509.DNSName("localhost"),
                                       x509.IPAddress(ipaddress.ip_address("127.0.0.1"))])
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_name).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=True, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(san, critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return _key_pem(key), cert.public_bytes(serialization.Encoding.PEM)


def make_keys(out: str | Path, robots: int, force: bool = False, days: int = 365) -> list[Path]:
    """A fresh CA and one key and certificate per role of an N-robot run in out; returns the files written."""
    if robots < 1:
        raise ConfigError(f"--robots must be at least 1, got {robots}")
    if not 1 <= days <= 3650:
        raise ConfigError(f"--days must be in 1..3650, got {days}")
    d = Path(out)
    if d.exists() and not d.is_dir():
        raise ConfigError(f"--out {d} exists and is not a directory")
    names = [CA_CERT, CA_KEY, *(f"{r}.{ext}" for r in roles(robots) for ext in ("crt", "key"))]
    existing = [n for n in names if (d / n).exists()]
    if existing and not force:
        raise ConfigError(f"{d} already holds keys ({existing[0]}, ...); give --force to replace them")
    try:
        d.mkdir(parents=True, exist_ok=True)
        os.chmod(d, 0o700)
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_name = _name("fovguard-ca")
        now = dt.datetime.now(dt.timezone.utc)
        ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
              .serial_number(x509.random_serial_number()).not_valid_before(now - dt.timedelta(minutes=5))
              .not_valid_after(now + dt.timedelta(days=days))
              .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
              .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                           data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                           crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
              .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
              .sign(ca_key, hashes.SHA256()))
        _write(d / CA_KEY, _key_pem(ca_key), 0o600)
        _write(d / CA_CERT, ca.public_bytes(serialization.Encoding.PEM), 0o644)
        for role in roles(robots):
            key_pem, cert_pem = _issue(role, ca_key, ca_name, days)
            _write(d / f"{role}.key", key_pem, 0o600)
            _write(d / f"{role}.crt", cert_pem, 0o644)
    except OSError as err:
        raise ConfigError(f"--out {d}: cannot write the keys ({err.strerror or err})") from None
    return [d / n for n in names]


def write_router_config(out: str | Path, robots: int, run: str, keys_at: str | None = None,
                        truth_for_robots: bool = False) -> Path:
    """out/router.json5 for a router that finds this keys directory at keys_at (default: out itself)."""
    d = Path(out)
    ident = load_identity(d, ROUTER)
    if keys_at is not None:
        at = Path(keys_at)
        ident = Identity(ident.role, at / CA_CERT, at / f"{ROUTER}.crt", at / f"{ROUTER}.key")
    cfg = router_config(Keys(run), robots, ident, truth_for_robots=truth_for_robots)
    path = d / ROUTER_CONFIG
    _write(path, (json.dumps(cfg, indent=2) + "\n").encode(), 0o644)
    return path
