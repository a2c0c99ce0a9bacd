"""A broker URL: ``mqtt://[user[:pass]@]host[:port]`` or ``mqtts://...``, parsed and redacted (domain
code: the config checks it, the bus connects with it, logs and run folders print it redacted).
"""

from __future__ import annotations

import dataclasses
from urllib.parse import quote, unquote, urlsplit

__all__ = ["BrokerAddress", "parse_broker_url", "redact_url"]


@dataclasses.dataclass(frozen=True)
class BrokerAddress:
    """A parsed broker URL.

    Attributes
    ----------
    host : str
        Broker host name or IP.
    port : int
        TCP port (default 1883 for ``mqtt``, 8883 for ``mqtts``).
    tls : bool
        True for ``mqtts://``.
    username, password : str or None
        Credentials from ``user:pass@`` (percent-decoded). The password is left out of
        ``repr()`` and ``str()``.
    """

    host: str
    port: int
    tls: bool = False
    username: str | None = None
    password: str | None = dataclasses.field(default=None, repr=False)

    def __str__(self) -> str:
        """The URL without the password: ``mqtts://user@host:port``."""
        user = f"{quote(self.username, safe='')}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}{self.host}:{self.port}"


def parse_broker_url(url: str) -> BrokerAddress:
    """Parse ``mqtt://[user[:pass]@]host[:port]`` or ``mqtts://...``.

    Raises
    ------
    ValueError
        Unknown scheme, missing host, bad port, or a path/query part.
    """
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "mqtts"):
        raise ValueError(f"broker URL {url!r}: scheme must be mqtt:// or mqtts://")
    if not parts.hostname:
        raise ValueError(f"broker URL {url!r}: missing host")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError(f"broker URL {url!r}: unexpected path, query or fragment")
    tls = parts.scheme == "mqtts"
    try:
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"broker URL {url!r}: {exc}") from None
    return BrokerAddress(
        host=parts.hostname,
        port=port if port is not None else (8883 if tls else 1883),
        tls=tls,
        username=unquote(parts.username) if parts.username is not None else None,
        password=unquote(parts.password) if parts.password is not None else None,
    )


def redact_url(url: str) -> str:
    """``url`` with any password replaced by ``***`` (for logs, summaries, files). Never raises."""
    try:
        parts = urlsplit(url)
        if parts.password is None:
            return url
        host = parts.netloc.rpartition("@")[2]
        return parts._replace(netloc=f"{parts.username}:***@{host}").geturl()
    except ValueError:
        return "<unparsable broker URL>"
