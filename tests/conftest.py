"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "real-data"


@pytest.fixture(autouse=True, scope="session")
def _evo_settings_in_a_temporary_home(tmp_path_factory):
    """evo.tools writes ~/.evo/settings.json when first imported (its path is fixed at import):
    import it once with HOME in a temporary folder, so the tests leave the user's home alone."""
    import os

    home = os.environ.get("HOME")
    os.environ["HOME"] = str(tmp_path_factory.mktemp("home"))
    try:
        import evo.tools.settings  # noqa: F401
    except ImportError:  # the tests that need evo say so themselves
        pass
    finally:
        if home is None:
            del os.environ["HOME"]
        else:
            os.environ["HOME"] = home
    yield


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def real_data() -> Path:
    """The real logs in ../shared/real-data (tests using it skip when it is absent)."""
    if not REAL_DATA.is_dir():
        pytest.skip("../shared/real-data not present")
    return REAL_DATA
