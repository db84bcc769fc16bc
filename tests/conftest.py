"""Shared test set-up."""

import pytest


@pytest.fixture(autouse=True)
def _run_in_tmp(tmp_path, monkeypatch):
    """Every test runs in its own folder: MuJoCo writes MUJOCO_LOG.TXT into the working directory
    when it warns, and nothing a test does should land in the checkout."""
    monkeypatch.chdir(tmp_path)
