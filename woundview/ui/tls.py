"""TLS for the app: a supplied clinic certificate, else a self-signed one made on first run."""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import logging
import os
import socket
import ssl
from pathlib import Path

from ..errors import InputError

log = logging.getLogger(__name__)


def server_context(cert: Path, key: Path) -> ssl.SSLContext:
    """A server context with TLS ≥ 1.2 from PEM files; a clear error when they do not load."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    for p in (cert, key):
        if not Path(p).is_file():
            raise InputError(f"{p}: TLS file not found")
    try:
        ctx.load_cert_chain(str(cert), str(key))
    except (ssl.SSLError, ValueError) as exc:
        raise InputError(f"{cert} / {key}: not a matching PEM certificate and private key ({exc})") from exc
    return ctx


def fingerprint_sha256(cert_pem: Path) -> str:
    """The certificate's SHA-256 fingerprint as browsers show it (AA:BB:…)."""
    der = ssl.PEM_cert_to_DER_cert(Path(cert_pem).read_text())
    d = hashlib.sha256(der).hexdigest().upper()
    return ":".join(d[i : i + 2] for i in range(0, len(d), 2))


def ensure_self_signed(folder: Path, names: list[str]) -> tuple[Path, Path, bool]:
    """``folder/cert.pem`` and ``folder/key.pem``, made now (ECDSA P-256, 2 years) if absent.

    ``names`` are host names or IP addresses put in the certificate's subject
    alternative names.  Returns (cert, key, created).
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    folder = Path(folder)
    cert_p, key_p = folder / "cert.pem", folder / "key.pem"
    if cert_p.is_file() and key_p.is_file():
        return cert_p, key_p, False
    folder.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    sans: list[x509.GeneralName] = []
    for n in dict.fromkeys(names):
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            sans.append(x509.DNSName(n))
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, f"woundview on {socket.gethostname()}"),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "woundview (self-signed)"),
        ]
    )
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=730))
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .sign(key, hashes.SHA256())
    )
    key_bytes = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(key_p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(key_bytes)
    cert_p.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    log.info("made a self-signed certificate %s", cert_p)
    return cert_p, key_p, True
