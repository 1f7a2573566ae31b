"""Shared fixtures. Warp kernels are compiled once up front (with progress on the terminal) and
cached in the project's .cache/warp, so later test runs start in seconds."""

import os
import sys

import numpy as np
import pytest

import gfem_sim
from gfem_sim import logs
from gfem_sim.kernels import prepare_kernels


def pytest_sessionstart(session):
    logs.configure()  # compile progress on the terminal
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
