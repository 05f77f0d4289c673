"""hil_sim sets passive OpenMP waiting before numba loads OpenMP, and leaves a user's choice alone."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = "import hil_sim, os; print(os.environ['OMP_WAIT_POLICY'])"


@pytest.mark.parametrize(("preset", "expected"), [(None, "PASSIVE"), ("ACTIVE", "ACTIVE")])
def test_openmp_wait_policy_defaults_to_passive(preset: str | None, expected: str) -> None:
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if preset is not None:
        env["OMP_WAIT_POLICY"] = preset
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected
