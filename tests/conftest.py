from pathlib import Path

import pytest

# The real recordings live beside the checkout (../shared/data/cphs2017); tests skip without them.
CPHS_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "cphs2017"


@pytest.fixture
def cphs_dir():
    if not CPHS_DIR.is_dir():
        pytest.skip(f"real recordings not found at {CPHS_DIR}")
    return CPHS_DIR
