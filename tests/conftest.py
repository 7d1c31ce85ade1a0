"""Test-wide fixtures: the verification cache lives in a temporary folder, never in the
user's cache directory."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    folder = tmp_path_factory.mktemp("nsverify-cache")
    patch = pytest.MonkeyPatch()
    patch.setenv("NSVERIFY_CACHE_DIR", str(folder))
    yield folder
    patch.undo()


@pytest.fixture
def torch_one_thread() -> Iterator[None]:
    """torch at one intra-op thread, as nsverify.training.formal runs it (tiny batched ops
    gain nothing from threads), restored after the test."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
