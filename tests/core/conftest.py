"""Shared fixtures of the core tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from fsw.cli import DEPLOYMENTS_DIR, main


@pytest.fixture
def truncated_toy_mcap(tmp_path: Path) -> Path:
    """A toy run recorded in small chunks, cut to its first two thirds as a crash would leave it."""
    small_chunks = tmp_path / "toy_small_chunks.toml"
    small_chunks.write_text((DEPLOYMENTS_DIR / "toy.toml").read_text() + "\n[recorder]\nchunk_size = 16384\n")
    assert main(["run", "--deployment", str(small_chunks), "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    data = (tmp_path / "run" / "telemetry.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    return cut
