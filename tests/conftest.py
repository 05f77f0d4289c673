"""Suite-wide test settings.

Hypothesis runs derandomized by default: every run tries the same examples, so a CI result depends on
the code alone and a failure reproduces exactly. `HYPOTHESIS_PROFILE=explore make test` searches new
examples (random, with the example database) when hunting for edge cases.
"""

import os

from hypothesis import settings

settings.register_profile("deterministic", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))
