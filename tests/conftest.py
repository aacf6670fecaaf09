from pathlib import Path

import pytest

from pipeline.config import Config, load_config

REPO = Path(__file__).resolve().parent.parent
PAPER_CONFIG = REPO / "configs" / "paper_table1.yaml"


@pytest.fixture(scope="session")
def paper_config() -> Config:
    return load_config(PAPER_CONFIG)
