"""Suite-wide test settings.

Hypothesis runs derandomized by default: every run tries the same examples, so a CI result depends on
the code alone and a failure reproduces exactly. `HYPOTHESIS_PROFILE=explore make test` searches new
examples (random, with the example database) when hunting for edge cases.
"""

import os
import shutil

import pytest
from hypothesis import settings

settings.register_profile("deterministic", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


@pytest.fixture
def chromium() -> str:
    """Debian's chromium for the report's browser tests. Missing, it fails the test (CI must run them):
    `FSW_ALLOW_NO_BROWSER=1` turns that into a skip on a machine where it cannot be installed."""
    path = shutil.which("chromium")
    if path is None:
        if os.environ.get("FSW_ALLOW_NO_BROWSER", "") not in ("", "0"):
            pytest.skip("chromium is not installed (FSW_ALLOW_NO_BROWSER is set)")
        pytest.fail("Debian's chromium is not installed: `make browser` installs it "
                    "(FSW_ALLOW_NO_BROWSER=1 skips the browser tests instead)")
    return path
