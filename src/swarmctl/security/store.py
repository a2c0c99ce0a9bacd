"""The swarm's secrets folder: message keys, certificates, broker passwords and ACL, on disk.

Layout (every directory 0700, every file 0600)::

    <root>/
      ground/keys                 swarm key + ground-station Ed25519 key pair (signs commands)
      drones/<id>/keys            swarm key + ground-station public key only
      ca.crt, ca.key              the swarm's CA (TLS only; ca.key is needed only to add members)
      broker/server.crt|.key      the broker's certificate (SAN: 127.0.0.1, localhost, the broker URL's host)
      broker/passwd, broker/acl   mosquitto password file and ACL
      ground/ and drones/<id>/ also hold ca.crt, client.crt, client.key, username, password (TLS only)

A member's folder (``drones/<id>/``) is self-contained: it is what goes onto that drone's
companion computer. ``ground/keys`` is the source of truth of the swarm key; a folder without it
(a companion computer's copy) can be read but not extended.

The root is ``security.secrets`` of the config (relative to the config file), else
``$SWARMCTL_HOME/swarms/<swarm>`` (``SWARMCTL_HOME`` defaults to ``~/.swarmctl``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import secrets
import ssl
import tempfile
from collections.abc import Iterable
from pathlib import Path

from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from swarmctl.bus.auth import SWARM_KEY_B, MessageKeys
from swarmctl.security import pki
from swarmctl.security.mosquitto_auth import acl_text, password_line

__all__ = [
    "ENV_HOME",
    "GROUND",
    "BrokerFiles",
    "MemberSecrets",
    "SecretsError",
    "TlsFiles",
    "broker_files",
    "default_root",
    "ensure",
    "load_keys_file",
    "load_member",
    "member_dir",
    "save_keys_file",
]

ENV_HOME = "SWARMCTL_HOME"
"""Environment variable naming the folder of auto-generated swarm secrets (default ``~/.swarmctl``)."""

GROUND = "ground"
"""Member name (folder, MQTT user name) of the ground stations."""

_LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")


class SecretsError(RuntimeError):
    """Secrets missing, unreadable or inconsistent; the message names the path and the fix."""


@dataclasses.dataclass(frozen=True)
class TlsFiles:
    """A member's TLS client files.

    Attributes
    ----------
    ca : Path
        The swarm CA certificate (verifies the broker).
    cert, key : Path
        The member's client certificate and private key.
    """

    ca: Path
    cert: Path
    key: Path

    def context(self) -> ssl.SSLContext:
        """A client context: TLS >= 1.2, the broker verified against the swarm CA, our certificate presented."""
        ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=str(self.ca))
        ctx.minimum_version = ssl.TLSVersion.TLSv1_2
        ctx.load_cert_chain(str(self.cert), str(self.key))
        return ctx


@dataclasses.dataclass(frozen=True)
class MemberSecrets:
    """What one member (a drone or the ground station) needs to join the bus.

    Attributes
    ----------
    name : str
        Drone id, or :data:`GROUND`.
    keys : MessageKeys
        Message keys (the private command key only for the ground station).
    username : str or None
        MQTT user name (TLS setups).
    password : str or None
        MQTT password (never in ``repr``).
    tls : TlsFiles or None
        Client certificate files (TLS setups).
    """

    name: str
    keys: MessageKeys
    username: str | None = None
    password: str | None = dataclasses.field(default=None, repr=False)
    tls: TlsFiles | None = None


@dataclasses.dataclass(frozen=True)
class BrokerFiles:
    """Files a secured mosquitto reads.

    Attributes
    ----------
    ca, cert, key : Path
        CA certificate (verifies clients), server certificate and key.
    passwd, acl : Path
        Password file and ACL.
    """

    ca: Path
    cert: Path
    key: Path
    passwd: Path
    acl: Path


def default_root(swarm: str) -> Path:
    """``$SWARMCTL_HOME/swarms/<swarm>`` (``~/.swarmctl`` when the variable is unset)."""
    home = os.environ.get(ENV_HOME) or str(Path.home() / ".swarmctl")
    return Path(home) / "swarms" / swarm


def member_dir(root: Path, member: str) -> Path:
    """Folder of a member: ``<root>/ground`` or ``<root>/drones/<id>``."""
    return root / GROUND if member == GROUND else root / "drones" / member


def _username(member: str) -> str:
    """MQTT user name: ``ground`` or ``drone-<id>`` (the prefix keeps a drone named 'ground' apart)."""
    return GROUND if member == GROUND else f"drone-{member}"


# ------------------------------------------------------------------------------------- files


def _mkdir_private(path: Path) -> None:
    """Create ``path`` and its missing parents, each mode 0700 (existing folders are left alone)."""
    if path.is_dir():
        return
    _mkdir_private(path.parent)
    path.mkdir(mode=0o700, exist_ok=True)
    os.chmod(path, 0o700)


def _write_private(path: Path, data: bytes | str) -> None:
    """Atomic write, mode 0600 from the start (never briefly world-readable)."""
    _mkdir_private(path.parent)
    raw = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _read(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except OSError as err:
        raise SecretsError(f"{path}: cannot read the {what}: {err.strerror}") from None


def save_keys_file(keys: MessageKeys, path: Path) -> None:
    """Write message keys as ``name: hex`` lines (the private key only if ``keys`` has it)."""
    pub = keys.ground_public.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    lines = ["# swarmctl message keys: secret, keep mode 0600", f"swarm_key: {keys.swarm_key.hex()}",
             f"ground_public: {pub.hex()}"]
    if keys.ground_private is not None:
        raw = keys.ground_private.private_bytes(serialization.Encoding.Raw, serialization.PrivateFormat.Raw,
                                                serialization.NoEncryption())
        lines.append(f"ground_private: {raw.hex()}")
    _write_private(Path(path), "\n".join(lines) + "\n")


def load_keys_file(path: Path | str) -> MessageKeys:
    """Read a keys file written by :func:`save_keys_file`.

    Raises
    ------
    SecretsError
        Unreadable, or a line that is not ``swarm_key``/``ground_public``/``ground_private`` with
        the right number of hex digits.
    """
    path = Path(path)
    fields: dict[str, bytes] = {}
    sizes = {"swarm_key": SWARM_KEY_B, "ground_public": 32, "ground_private": 32}
    try:
        text = _read(path, "message keys").decode("ascii")
    except UnicodeDecodeError:
        raise SecretsError(f"{path}: not a swarmctl keys file (not ASCII)") from None
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        name, _, value = line.partition(":")
        name, value = name.strip(), value.strip()
        try:
            raw = bytes.fromhex(value)
        except ValueError:
            raw = b""
        if name not in sizes or len(raw) != sizes[name] or name in fields:
            raise SecretsError(f"{path}: line {n}: expected one of {', '.join(sizes)} with "
                               f"{2 * sizes.get(name, 32)} hex digits, once")
        fields[name] = raw
    if "swarm_key" not in fields or "ground_public" not in fields:
        raise SecretsError(f"{path}: needs swarm_key and ground_public")
    public = Ed25519PublicKey.from_public_bytes(fields["ground_public"])
    private = None
    if "ground_private" in fields:
        private = Ed25519PrivateKey.from_private_bytes(fields["ground_private"])
        if private.public_key().public_bytes_raw() != fields["ground_public"]:
            raise SecretsError(f"{path}: ground_private does not match ground_public")
    return MessageKeys(fields["swarm_key"], public, private)


# ------------------------------------------------------------------------------ make / read


def ensure(root: Path, swarm: str, drones: Iterable[str], *, tls: bool = False,
           hosts: Iterable[str] = ()) -> None:
    """Create whatever is missing so that every drone and the ground station can join (idempotent).

    Parameters
    ----------
    root : Path
        Secrets folder.
    swarm : str
        Swarm id (CA name, ACL topics).
    drones : iterable of str
        Drone ids that need a folder.
    tls : bool
        Also the CA, the broker certificate, client certificates, passwords and the ACL.
    hosts : iterable of str
        Extra names/addresses the broker certificate must be valid for (the broker URL's host).

    Raises
    ------
    SecretsError
        The folder has drone keys but no ground keys (a companion computer's copy), or a CA
        certificate without its key.
    """
    root = Path(root)
    drones = list(drones)
    ground_keys_path = member_dir(root, GROUND) / "keys"
    if ground_keys_path.exists():
        keys = load_keys_file(ground_keys_path)
    else:
        if any((member_dir(root, d) / "keys").exists() for d in drones):
            raise SecretsError(f"{root}: has drone keys but no {ground_keys_path}: members can only be added "
                               "where the ground keys are (run `swarmctl secure init` there)")
        keys = MessageKeys.generate()
        save_keys_file(keys, ground_keys_path)
    for d in drones:
        if not (member_dir(root, d) / "keys").exists():
            save_keys_file(keys.drone_keys(), member_dir(root, d) / "keys")
    if tls:
        _ensure_tls(root, swarm, drones, tuple(dict.fromkeys((*_LOCAL_HOSTS, *hosts))))


def _ensure_tls(root: Path, swarm: str, drones: list[str], hosts: tuple[str, ...]) -> None:
    ca_crt, ca_key = root / "ca.crt", root / "ca.key"
    if ca_crt.exists() != ca_key.exists():
        raise SecretsError(f"{root}: ca.crt and ca.key must both exist (or neither, to make a new CA)")
    if not ca_crt.exists():
        made = pki.make_ca(f"swarmctl {swarm} CA")
        _write_private(ca_key, made.key_pem)
        _write_private(ca_crt, made.cert_pem)
    ca = pki.CertKey(_read(ca_crt, "CA certificate"), _read(ca_key, "CA key"))
    broker = root / "broker"
    server_crt = broker / "server.crt"
    if not server_crt.exists() or not set(hosts) <= pki.san_hosts(server_crt.read_bytes()):
        made = pki.issue(ca, hosts[0], server_hosts=hosts)
        _write_private(broker / "server.key", made.key_pem)
        _write_private(server_crt, made.cert_pem)
    users: dict[str, str] = {}
    lines = []
    for member in [GROUND, *drones]:
        d = member_dir(root, member)
        user = _username(member)
        if not (d / "client.crt").exists() or (d / "ca.crt").read_bytes() != ca.cert_pem:
            made = pki.issue(ca, user)
            _write_private(d / "client.key", made.key_pem)
            _write_private(d / "client.crt", made.cert_pem)
            _write_private(d / "ca.crt", ca.cert_pem)
        if not (d / "password").exists():
            _write_private(d / "password", secrets.token_urlsafe(24) + "\n")
        _write_private(d / "username", user + "\n")
        lines.append(password_line(user, (d / "password").read_text().strip()))
        if member != GROUND:
            users[member] = user
    _write_private(broker / "passwd", "\n".join(lines) + "\n")
    _write_private(broker / "acl", acl_text(swarm, users, GROUND))


def load_member(root: Path, member: str, *, tls: bool = False) -> MemberSecrets:
    """The secrets of one member.

    Parameters
    ----------
    root : Path
        Secrets folder.
    member : str
        Drone id, or :data:`GROUND`.
    tls : bool
        Also load (and require) the TLS client files and the broker credentials.

    Raises
    ------
    SecretsError
        Something missing or unreadable (the message says what and how to make it).
    """
    d = member_dir(Path(root), member)
    hint = "make them with `swarmctl secure init --graph FILE` (or copy this member's folder from where it was made)"
    if not (d / "keys").exists():
        raise SecretsError(f"{d / 'keys'}: no message keys for {member!r}; {hint}")
    keys = load_keys_file(d / "keys")
    if not tls:
        return MemberSecrets(member, keys)
    for name in ("ca.crt", "client.crt", "client.key", "username", "password"):
        if not (d / name).exists():
            raise SecretsError(f"{d / name}: missing (security.tls is on); {hint}")
    return MemberSecrets(member, keys, username=_read(d / "username", "user name").decode().strip(),
                         password=_read(d / "password", "password").decode().strip(),
                         tls=TlsFiles(d / "ca.crt", d / "client.crt", d / "client.key"))


def broker_files(root: Path) -> BrokerFiles:
    """The files of a secured broker (after :func:`ensure` with ``tls=True``).

    Raises
    ------
    SecretsError
        One of them is missing.
    """
    root = Path(root)
    files = BrokerFiles(root / "ca.crt", root / "broker" / "server.crt", root / "broker" / "server.key",
                        root / "broker" / "passwd", root / "broker" / "acl")
    for f in dataclasses.astuple(files):
        if not f.exists():
            raise SecretsError(f"{f}: missing; make the broker files with `swarmctl secure init --graph FILE`")
    return files
