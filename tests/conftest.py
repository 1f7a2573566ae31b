"""Shared fixtures. Warp kernels are compiled once up front (with progress on the terminal) and
cached in the project's .cache/warp, so later test runs start in seconds."""

import os
import sys

import numpy as np
import pytest

import gfem_sim
from gfem_sim import logs
from gfem_sim.kernels import prepare_kernels


#: The device the `device` fixture gives: `cpu` in CI; GFEM_TEST_DEVICE=cuda runs the same
#: physics tests on the GPU (the GPU job does, on the H100).
TEST_DEVICE = os.environ.get("GFEM_TEST_DEVICE", "cpu")


def pytest_sessionstart(session):
    logs.configure()  # compile progress on the terminal
    device = gfem_sim.init(TEST_DEVICE)
    capture = session.config.pluginmanager.getplugin("capturemanager")
    if capture is not None:
        with capture.global_and_fixture_disabled():
            prepare_kernels(device)
    else:
        prepare_kernels(device)


@pytest.fixture(scope="session")
def device():
    return gfem_sim.init(TEST_DEVICE)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def ros_env(monkeypatch):
    """The environment of tests that use the middleware (also passed to node subprocesses)."""
    # A domain of its own for each test run, localhost only: parallel CI jobs never cross-talk.
    # Within 1..101: higher ids put Fast DDS's ports into Linux's ephemeral range, where
    # discovery between processes silently fails (ROS 2 docs, "The ROS_DOMAIN_ID").
    monkeypatch.setenv("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
    return dict(os.environ)


@pytest.fixture
def ros(ros_env):
    import rclpy

    rclpy.init()
    yield rclpy
    rclpy.try_shutdown()


#: The size of the positional differences another CPU's rounding makes, and more: a relative
#: 1e-12 of the body's size (rounding of one operation is 1e-16; replays of the shipped bags on
#: another CPU measured up to 3e-8 m after a tear, docs/determinism.md).
PERTURBATION = 1.0e-12


def perturbed(positions, scale: float = PERTURBATION, seed: int = 2112) -> np.ndarray:
    """`positions` (n, 3) [m] each moved by up to `scale` times the body's size, in random
    directions (nodes at 0 move too, unlike with a relative perturbation of each coordinate)."""
    X = np.asarray(positions, dtype=np.float64)
    size = float(np.max(X.max(axis=0) - X.min(axis=0)))
    return X + scale * size * np.random.default_rng(seed).uniform(-1.0, 1.0, X.shape)


@pytest.fixture(params=["exact", "perturbed"])
def other_cpu(request):
    """Runs a test twice: with positions as given, and as another CPU might round them
    (`perturbed`). Call it on the initial (or rest) positions: outcomes that hold only one way
    are decided by rounding."""
    return (lambda positions: np.asarray(positions, dtype=np.float64)) if request.param == "exact" else perturbed
