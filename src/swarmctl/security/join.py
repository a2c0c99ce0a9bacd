"""How a member joins the bus under the config's ``security`` section.

* :func:`prepare` — for commands that run the whole swarm on this machine (``fly``,
  ``endurance``, ``secure init``): make the secrets that are missing.
* :func:`bus_kwargs` / :func:`member_bus` — a :class:`~swarmctl.bus.peer_bus.PeerBus` of one
  member (a drone id, or :data:`~swarmctl.security.store.GROUND` for the monitor and ``fly``'s
  progress view) with its message keys and, with ``security.tls``, its TLS client certificate,
  user name and password. Nothing is generated here: a member whose secrets are missing gets a
  :class:`~swarmctl.security.store.SecretsError` saying how to make them.
* :func:`secure_broker` — the mosquitto of the secure bus.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from swarmctl.bus.auth import MessageAuth
from swarmctl.bus.broker import MosquittoBroker
from swarmctl.bus.peer_bus import PeerBus, parse_broker_url
from swarmctl.config import SecurityConfig, SwarmConfig
from swarmctl.security import store

__all__ = ["bus_kwargs", "member_bus", "prepare", "secrets_root", "secure_broker"]


def secrets_root(cfg: SwarmConfig) -> Path:
    """``security.secrets`` (relative to the config file), else the default folder of the swarm."""
    if cfg.security.secrets:
        p = Path(cfg.security.secrets).expanduser()
        return p if p.is_absolute() else (Path(cfg.path).parent if cfg.path else Path.cwd()) / p
    return store.default_root(cfg.swarm)


def _broker_hosts(cfg: SwarmConfig) -> tuple[str, ...]:
    """The config broker's host, when it is a TLS one (the broker certificate must name it)."""
    if cfg.broker:
        address = parse_broker_url(cfg.broker)
        if address.tls:
            return (address.host,)
    return ()


def prepare(cfg: SwarmConfig) -> Path:
    """Make the missing secrets of ``cfg`` (message keys; with ``security.tls`` the CA, certificates,
    passwords and ACL); return the secrets folder. Nothing is made when both are off."""
    root = secrets_root(cfg)
    if cfg.security.message_auth or cfg.security.tls:
        store.ensure(root, cfg.swarm, [d.id for d in cfg.drones], tls=cfg.security.tls, hosts=_broker_hosts(cfg))
    return root


def bus_kwargs(root: Path, member: str, security: SecurityConfig) -> dict[str, Any]:
    """Keyword arguments of :class:`PeerBus` for ``member`` under ``security``.

    Raises
    ------
    SecretsError
        The member's secrets are missing or unreadable.
    """
    if not (security.message_auth or security.tls):
        return {}
    secrets = store.load_member(root, member, tls=security.tls)
    kw: dict[str, Any] = {}
    if security.message_auth:
        kw["auth"] = MessageAuth(secrets.keys, security.freshness_s)
    if secrets.tls is not None:
        kw.update(username=secrets.username, password=secrets.password, tls_context=secrets.tls.context())
    return kw


def member_bus(cfg: SwarmConfig, url: str, bus_id: str, neighbours, *, member: str | None = None,
               **kw: Any) -> PeerBus:
    """The PeerBus ``bus_id`` of ``cfg``'s swarm with the secrets of ``member`` (default ``bus_id``).

    Parameters
    ----------
    cfg : SwarmConfig
        Swarm and ``security`` section.
    url : str
        Broker URL.
    bus_id : str
        Drone id on the bus (topic and MQTT client id).
    neighbours : iterable of str
        In-neighbours.
    member : str or None
        Whose secrets: a drone id or ``"ground"``.
    **kw
        Other PeerBus arguments (``role``, ``discover``, ...).
    """
    kw.update(bus_kwargs(secrets_root(cfg), member or bus_id, cfg.security))
    return PeerBus(url, cfg.swarm, bus_id, neighbours, **kw)


def secure_broker(cfg: SwarmConfig, host: str = "127.0.0.1", port: int | None = None) -> MosquittoBroker:
    """A (not yet started) mosquitto with the swarm's TLS files, password file and ACL.

    Raises
    ------
    SecretsError
        The broker files are missing (run :func:`prepare` or ``swarmctl secure init`` first).
    """
    return MosquittoBroker(port, host=host, secure=store.broker_files(secrets_root(cfg)))
