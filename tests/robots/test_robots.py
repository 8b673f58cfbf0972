"""tracegen.robots stands apart from the simulator: robot-only models, the experts' IK on every arm."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tracegen.errors import InputError


def test_executing_a_trace_needs_no_simulator():
    code = (
        "import sys; import tracegen.control.execute as e, tracegen.control.plan, tracegen.robots.ik;"
        "ik = e.build_ik('fr3'); assert ik.description.name == 'fr3';"
        "bad = sorted(m for m in sys.modules if m.startswith('tracegen.sim'));"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("name", ["fr3", "ur5e", "small_arm", "bimanual"])
def test_the_experts_ik_reaches_poses_near_home_on_every_arm(name):
    pytest.importorskip("mink")
    from tracegen.robots import robot_model
    from tracegen.robots.ik import EXPERT_IK, MinkIK

    alone = robot_model(name)
    ik = MinkIK.from_robot_model(alone, EXPERT_IK)
    home = np.asarray(alone.spec.home_q)
    rng = np.random.default_rng(3)
    for _ in range(3):
        goal = np.clip(home + rng.uniform(-0.15, 0.15, home.shape), ik.q_min, ik.q_max)
        if name == "bimanual":
            goal[6:] = home[6:]  # the passive arm stays at home
        target = ik.fk(goal)
        sol = ik.solve(target, home, q_posture=home)
        assert sol.position_error_m < 2e-4 and sol.rotation_error_rad < 2e-3, (name, sol)
    if name == "bimanual":
        np.testing.assert_allclose(sol.q[6:], home[6:], atol=1e-6)  # the posture keeps the passive arm


def test_robot_model_rejects_unknown_robots():
    from tracegen.robots import robot_model

    with pytest.raises(InputError, match="unknown"):
        robot_model("r2d2")


def _imports(path) -> set[str]:
    """Every module a source file imports (module level or inside functions)."""
    import ast

    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def test_robots_never_import_the_simulator_and_episode_and_ground_truth_do_not_import_each_other():
    from pathlib import Path

    import tracegen

    root = Path(tracegen.__file__).parent
    for path in (root / "robots").glob("*.py"):
        assert not any(m.startswith("tracegen.sim") for m in _imports(path)), path.name
    assert "tracegen.sim.ground_truth" not in _imports(root / "sim" / "episode.py")
    assert "tracegen.sim.episode" not in _imports(root / "sim" / "ground_truth.py")
