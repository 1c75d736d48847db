"""CPU timers wrapped round functions, for the split scripts (``cycle_times.py``,
``round_times.py``, ``stage_times.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wrap(
    owner, name: str, record: Callable[[float], None], when: Callable[[], bool] | None = None
) -> None:
    """Replace ``owner.name`` by the same function handing its CPU seconds
    (``time.process_time``) to ``record``; with ``when``, only the calls made while it holds."""
    f = getattr(owner, name)

    def timed(*args, **kwargs):
        if when is not None and not when():
            return f(*args, **kwargs)
        t0 = time.process_time()
        try:
            return f(*args, **kwargs)
        finally:
            record(time.process_time() - t0)

    setattr(owner, name, timed)
