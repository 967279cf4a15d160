"""synchro_controller's own tests, run by ``colcon test`` (the repository's tests/ hold the full suite)."""
from pathlib import Path

import pytest

from synchro_controller.campaign import load_campaign

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "config").glob("*.yaml"))


def test_configs_exist():
    assert CONFIGS


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.stem)
def test_shipped_campaigns_validate(path):
    c = load_campaign(path)
    assert c.runs
