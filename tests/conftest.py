"""Shared fixtures. Warp kernels are compiled once up front (with progress on the terminal) and
cached in the project's .cache/warp, so later test runs start in seconds."""

import numpy as np
import pytest

import gfem_sim
from gfem_sim.device import prepare_kernels


def pytest_sessionstart(session):
    device = gfem_sim.init("cpu")
    capture = session.config.pluginmanager.getplugin("capturemanager")
    if capture is not None:
        with capture.global_and_fixture_disabled():
            prepare_kernels(device)
    else:
        prepare_kernels(device)


@pytest.fixture(scope="session")
def device():
    return gfem_sim.init("cpu")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
