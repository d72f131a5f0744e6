from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.skip(
            f"needs the real data of ../shared/data (7-Scenes RedKitchen and stairs frames, a ScanNet room), "
            f"not found at {DATA}; see README, 'Tests'"
        )
    return DATA
