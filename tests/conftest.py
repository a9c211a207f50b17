"""Fixtures shared by the training and sweep tests: one tiny 7x7 NEWS dataset."""

import pytest

from jgppn.data import build_dataset
from jgppn.training import prepare_data


@pytest.fixture(scope="module")
def dataset():
    """64 / 24 / 24 mazes of 7x7 NEWS, seed 0."""
    return build_dataset(0, "news", 7, 64, 24, 24, batch_size=128, progress=False)


@pytest.fixture(scope="module")
def data(dataset):
    return prepare_data(dataset)
