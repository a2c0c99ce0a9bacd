"""One UDP datagram of MAVLink, parsed on its own (pure apart from the parser's buffer).

pymavlink's parser keeps unconsumed bytes between calls, as a serial stream needs. Over UDP
every datagram holds whole frames: left-over bytes of a truncated or forged frame would swallow
the start of the next, valid datagram. :func:`parse_datagram` drops them first, and turns the
exceptions pymavlink raises on some malformed frames (even with ``robust_parsing``) into a
count.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["parse_datagram", "reset_parser"]


def reset_parser(parser: mavlink.MAVLink) -> None:
    """Forget any partial frame the parser holds."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


def parse_datagram(parser: mavlink.MAVLink, data: bytes) -> tuple[list, bool]:
    """The messages of one datagram, and whether anything in it (or left from before) was bad.

    BAD_DATA pseudo-messages are dropped from the list (and make the flag true); UNKNOWN_* messages
    (valid frames of messages outside the dialect) are kept for the caller to count.
    """
    bad = False
    if parser.buf_len() > 0:
        bad = True
        reset_parser(parser)
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception:  # pymavlink raises on some malformed frames even when robust
        reset_parser(parser)
        return [], True
    good = [m for m in msgs if m.get_type() != "BAD_DATA"]
    return good, bad or len(good) != len(msgs)
