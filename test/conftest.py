"""Shared pytest setup: markers, and DDS kept on this machine with a per-run domain."""

import os

import pytest


def pytest_configure(config: pytest.Config) -> None:
    """Register the project's markers."""
    config.addinivalue_line('markers', 'slow: boots a real Linux kernel (User Mode Linux) for SocketCAN')
    config.addinivalue_line('markers', 'ros: starts several ROS 2 processes talking over DDS')


# Every ROS process a test starts inherits these unless the test sets its own.
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(20 + os.getpid() % 60))
