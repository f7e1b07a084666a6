"""Shared fixtures of the policy tests: one on-disk text cache per session (the real
MiniLM encoder runs once per unique instruction), one torch thread."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="session")
def text_cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("text_cache")


@pytest.fixture(autouse=True)
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
