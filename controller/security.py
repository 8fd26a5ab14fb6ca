"""The secured deployment profile: development credentials, and zenoh configurations that use them.

`init_secrets(DIR)` makes a development CA, a certificate and key for each principal
(controller, operator, monitor, router) and a password for each, plus the credentials file
(the user/password dictionary the listening node checks). `secure_config(...)` renders the
zenoh configuration of one principal from the templates in `config/` (TLS with mutual
authentication, user/password authentication, and, on the node that others connect to, the
access-control rules of `config/zenoh-acl.json5`), after checking that every file it names
exists and is readable.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import secrets
from pathlib import Path

from wristctl.config import DEFAULT_DIR, ConfigError

PRINCIPALS = ("controller", "operator", "monitor", "router")
TEMPLATES = {"listen": "zenoh-secure.json5", "client": "zenoh-secure-client.json5", "router": "zenoh-secure-router.json5"}


def init_secrets(directory: Path | str, hosts: tuple[str, ...] = ("localhost", "127.0.0.1")) -> Path:
    """Create a development CA, per-principal certificates, keys and passwords in `directory`.

    Nothing here is for production: the CA key sits beside the certificates it signed.
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)

    def write_key(path: Path, key) -> None:
        path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
        os.chmod(path, 0o600)

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "wristctl development CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
          .not_valid_after(now + datetime.timedelta(days=365))
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                                       encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    (d / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    write_key(d / "ca.key", ca_key)
    sans: list[x509.GeneralName] = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    credentials = []
    for who in PRINCIPALS:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, who)])).issuer_name(ca_name)
                .public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=90))
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .sign(ca_key, hashes.SHA256()))
        (d / f"{who}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        write_key(d / f"{who}.key", key)
        password = secrets.token_urlsafe(18)
        (d / f"{who}.password").write_text(password + "\n")
        os.chmod(d / f"{who}.password", 0o600)
        credentials.append(f"{who}:{password}")
    (d / "credentials.txt").write_text("\n".join(credentials) + "\n")
    os.chmod(d / "credentials.txt", 0o600)
    return d


def _readable(path: Path, what: str) -> None:
    if not path.is_file():
        raise ConfigError(f"secured profile: {what} {path} is missing (run `wristctl secure init {path.parent}`)")
    try:
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise ConfigError(f"secured profile: {what} {path} is unreadable ({e.strerror})") from None


def _parses(path: Path, what: str, key: bool) -> None:
    """A PEM certificate or private key that the TLS layer will accept; else ConfigError naming the file."""
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    data = path.read_bytes()
    try:
        if key:
            serialization.load_pem_private_key(data, password=None)
        else:
            x509.load_pem_x509_certificate(data)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"secured profile: {what} {path} is not a valid PEM {'key' if key else 'certificate'} ({e})") from None


def is_template(path: Path | str) -> bool:
    """True for a zenoh file of the secured profile (it names the secrets folder as {{secrets}})."""
    try:
        return "{{secrets}}" in Path(path).read_text()
    except OSError:
        return False


def secrets_dir(given: str | None) -> Path:
    """The secrets folder: the one given, else $WRISTCTL_SECRETS, else ./secrets."""
    return Path(given or os.environ.get("WRISTCTL_SECRETS") or "secrets")


def secure_config(secrets_dir: Path | str, principal: str, role: str, listen: list[str] | None = None,
                  connect: list[str] | None = None, config_dir: Path | None = None, template: Path | None = None):
    """The zenoh configuration of `principal` in `role` ("listen": the controller others connect to,
    "client": a node that connects, "router"), with every referenced file checked first. `template`
    overrides the shipped template of the role.

    Raises
    ------
    ConfigError
        A certificate, key, password or credentials file is missing or unreadable (named), or a
        template is invalid.
    """
    import json

    from wristctl.controller.transport import config_from_json5, set_json5

    if principal not in PRINCIPALS:
        raise ConfigError(f"secured profile: unknown principal {principal!r}; one of {', '.join(PRINCIPALS)}")
    d = Path(secrets_dir).resolve()
    cdir = Path(config_dir) if config_dir else DEFAULT_DIR
    needed = {"CA certificate": d / "ca.pem", "certificate": d / f"{principal}.pem", "private key": d / f"{principal}.key",
              "password file": d / f"{principal}.password"}
    if role in ("listen", "router"):
        needed["credentials file"] = d / "credentials.txt"
    for what, path in needed.items():
        _readable(path, what)
    _parses(d / "ca.pem", "CA certificate", key=False)
    _parses(d / f"{principal}.pem", "certificate", key=False)
    _parses(d / f"{principal}.key", "private key", key=True)
    password = (d / f"{principal}.password").read_text().strip()
    template = Path(template) if template else cdir / TEMPLATES[role]
    _readable(template, "zenoh template")
    text = (template.read_text().replace("{{secrets}}", str(d)).replace("{{user}}", principal)
            .replace("{{password}}", password))
    try:
        conf = config_from_json5(text)
        if role in ("listen", "router"):
            acl = cdir / "zenoh-acl.json5"
            _readable(acl, "access-control file")
            set_json5(conf, "access_control", acl.read_text())
        if listen is not None:
            set_json5(conf, "listen/endpoints", json.dumps(listen))
        if connect is not None:
            set_json5(conf, "connect/endpoints", json.dumps(connect))
    except ConfigError:
        raise
    except Exception as e:  # zenoh's ZError for an invalid configuration
        raise ConfigError(f"secured profile: {template.name} is not a valid zenoh configuration ({e})") from None
    return conf
