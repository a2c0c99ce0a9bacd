"""A scheduled motion-capture dropout (``"BODY:START_S:END_S[:MODE]"``): what a config's
``mocap.emulator.dropouts`` and ``swarmctl mocap-emulate --dropout`` name, and what the NatNet
emulator plays (domain code: the config validates it without importing the emulator).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

__all__ = ["Dropout"]


@dataclass(frozen=True, slots=True)
class Dropout:
    """A scheduled tracking loss on the stream clock ``t = frame_index / rate_hz``.

    Attributes
    ----------
    start_s, end_s : float
        Window ``start_s <= t < end_s`` [s of stream time].
    body : str or None
        Body affected; None means the whole stream stops (no frames sent in the window).
    mode : {"untracked", "missing"}
        For a body: streamed with tracking_valid clear, or left out of the frame.
    """

    start_s: float
    end_s: float
    body: str | None = None
    mode: Literal["untracked", "missing"] = "untracked"

    def active(self, t_s: float) -> bool:
        """True inside the window."""
        return self.start_s <= t_s < self.end_s

    @classmethod
    def parse(cls, spec: str) -> Dropout:
        """A dropout from its text form ``"BODY:START_S:END_S[:MODE]"`` (CLI flags, configs).

        ``BODY`` ``*`` stops the whole stream; ``MODE`` is ``untracked`` (default) or ``missing``.

        Raises
        ------
        ValueError
            Malformed text, non-finite or negative times, or ``START_S >= END_S``.
        """
        why = f"expected 'BODY:START_S:END_S' (seconds of stream time, START_S < END_S), got {spec!r}"
        if not isinstance(spec, str):
            raise ValueError(why)
        parts = spec.rsplit(":", 3) if spec.count(":") >= 3 else spec.rsplit(":", 2)
        mode = "untracked"
        if len(parts) == 4:
            if parts[3] not in ("untracked", "missing"):
                raise ValueError(why)
            mode = parts[3]
            parts = parts[:3]
        if len(parts) != 3 or not parts[0]:
            raise ValueError(why)
        try:
            start_s, end_s = float(parts[1]), float(parts[2])
        except ValueError:
            raise ValueError(why) from None
        if not (math.isfinite(start_s) and 0.0 <= start_s < end_s) or math.isnan(end_s):
            raise ValueError(why)
        return cls(start_s, end_s, None if parts[0] == "*" else parts[0], mode)  # type: ignore[arg-type]
