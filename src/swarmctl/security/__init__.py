"""swarmctl.security — the swarm's secrets: message keys, its CA and certificates, broker passwords and ACL.

:mod:`swarmctl.bus.auth` uses the keys on every message; :mod:`swarmctl.security.store` keeps
them on disk; :mod:`swarmctl.security.pki` and :mod:`swarmctl.security.mosquitto_auth` make the
TLS and broker files; ``swarmctl secure`` is the command line. See docs/security.md.
"""
