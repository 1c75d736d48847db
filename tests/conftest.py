import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """The real robot logs: $DIKTIOMETRIC_DATA, else ../shared/data beside the checkout."""
    return Path(os.environ.get("DIKTIOMETRIC_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = shared_data_dir()
    if not (d / "README.md").exists():
        pytest.skip(f"real robot logs not found in {d} (set DIKTIOMETRIC_DATA)")
    return d
