"""Free ports for the tests, disjoint between the pytest-xdist workers of one run.

A port from ``bind(("127.0.0.1", 0))`` comes from the kernel's ephemeral range, where every other
socket of the machine also gets its own (mock vehicles' senders, MQTT clients' local ends, the other
workers' picks): a port found free and closed may be taken before the test binds it a moment later,
and with several workers flying at once that stops being rare. Each worker therefore draws from its
own block of ports below the ephemeral range (which starts at 32768 on Linux), from a random start
(another pytest session on the same machine does not draw in step with this one), and checks every
candidate is free for both UDP and TCP right now. Never the shipped defaults (14540.., 1883).
"""

from __future__ import annotations

import itertools
import os
import random
import socket

_BASE = 20000
_BLOCK = 700
_WORKERS = 16  # blocks 20000..31199, below the ephemeral range; worker k uses block k % 16


def _worker_index() -> int:
    wid = os.environ.get("PYTEST_XDIST_WORKER", "")  # "gw3" under xdist, unset otherwise
    return int(wid[2:]) if wid.startswith("gw") and wid[2:].isdigit() else 0


_start = _BASE + (_worker_index() % _WORKERS) * _BLOCK
_counter = itertools.count(random.randrange(_BLOCK))


def _is_free(port: int) -> bool:
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True


def free_port() -> int:
    """A port of this worker's block that is free for UDP and TCP right now."""
    for _ in range(_BLOCK):
        port = _start + next(_counter) % _BLOCK
        if _is_free(port):
            return port
    raise RuntimeError(f"no free port in {_start}..{_start + _BLOCK - 1}")


def free_ports(n: int) -> list[int]:
    """``n`` distinct free ports (distinct: the counter does not repeat within a block)."""
    return [free_port() for _ in range(n)]
