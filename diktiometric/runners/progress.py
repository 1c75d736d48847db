"""The runners' progress bar: tqdm on a terminal, nothing otherwise (tqdm loads only then)."""

from __future__ import annotations


class _NoBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(enabled: bool, total: int | None, desc: str, unit: str):
    """A bar with ``update(n)`` and ``close()``; ``total`` None when the length is unknown."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False)
