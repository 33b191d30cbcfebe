"""One colour per vehicle, the same in the recording and in the report's figures (RGB 0-255)."""

from __future__ import annotations

_FOLLOWERS = [(230, 25, 75), (60, 180, 75), (0, 130, 200), (245, 130, 48), (145, 30, 180),
              (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128)]
LEADER = (255, 225, 25)


def colour(i: int) -> tuple[int, int, int]:
    """Follower i's colour (i >= 1; the palette repeats after ten)."""
    return _FOLLOWERS[(i - 1) % len(_FOLLOWERS)]
