"""Shared fixtures of the robot tests: the FR3's mink IK on the robot alone."""

from __future__ import annotations

import pytest

pytest.importorskip("mujoco")


@pytest.fixture(scope="session")
def fr3_ik():
    pytest.importorskip("mink")
    from tracegen.robots.ik import MinkIK

    return MinkIK.fr3()
