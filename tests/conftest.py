from pathlib import Path

import pytest

from pipeline.config import Config, load_config

REPO = Path(__file__).resolve().parent.parent
PAPER_CONFIG = REPO / "configs" / "paper_table1.yaml"
# Test files that take minutes, handed to a worker first: with `-n 2 --dist loadfile` (pyproject.toml) a file that
# starts last makes the whole suite wait on it, while started first it overlaps everything else.
LONGEST_FIRST = ("test_run_quick.py", "test_run_tiny.py", "test_orientation_run.py", "test_photos.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


@pytest.fixture(scope="session")
def paper_config() -> Config:
    return load_config(PAPER_CONFIG)
