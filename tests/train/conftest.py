"""Trainer tests share two cores with other jobs: one torch thread avoids oversubscription."""

import pytest


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield
