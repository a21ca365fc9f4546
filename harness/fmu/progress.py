"""Progress bars (tqdm) of the harness's long steps: what they share."""
from __future__ import annotations

import os


def terminal_size(stream) -> dict:
    """tqdm's ``ncols``, ``nrows`` for ``stream``: a terminal that reports no size (a bare
    pseudo-terminal) as 80 x 24, where tqdm would draw nothing; {} (tqdm's own) otherwise."""
    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, OSError, ValueError):
        return {}
    return {"ncols": size.columns or 80, "nrows": size.lines or 24}
