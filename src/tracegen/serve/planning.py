"""The ``plan`` endpoint's second half: the executed trace -> end-effector path -> joint trajectory.

One :class:`Planner` per server holds the FR3 inverse-kinematics model (built on first use; it needs
the ``sim`` extra) and runs :func:`tracegen.control.plan.plan_from_trace` exactly as ``tracegen execute``
does, with depth rescaling against the request's own depth.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from tracegen.errors import BackendUnavailableError, ConfigError
from tracegen.serve.schema import PlanRequest
from tracegen.serve.wire import WireError
from tracegen.trace import Trace


class Planner:
    """Plans traces for the built-in FR3 (see the module docstring). Thread-safe (one plan at a time)."""

    def __init__(self) -> None:
        self._ik: Any = None
        self._lock = threading.Lock()

    def _build_ik(self) -> Any:
        try:
            from tracegen.control.execute import build_ik
        except ImportError as err:  # mujoco / mink missing
            raise BackendUnavailableError(
                f"plan: needs the sim extra (pip install tracegen[sim]): {err}"
            ) from None
        return build_ik("fr3")

    def plan(self, request: PlanRequest, trace: Trace) -> dict[str, Any]:
        """Plan ``trace`` (predicted for ``request``) and return the response's ``plan`` map."""
        from tracegen.control.config import control_config
        from tracegen.control.plan import RobotState, plan_from_trace

        try:
            config = control_config(request.control, list(request.control_overrides))
        except ConfigError as err:
            raise WireError("control_overrides", str(err)) from None
        with self._lock:
            if self._ik is None:
                self._ik = self._build_ik()
            ik = self._ik
            state, home = None, None
            if request.q is not None:
                if request.q.shape != (ik.num_joints,):
                    raise WireError("q", f"expected {ik.num_joints} joint angles, got {request.q.size}")
                state = RobotState(request.q, request.opening)
            else:
                from tracegen.robots.fr3 import FR3_HOME_Q

                home = np.asarray(FR3_HOME_Q, dtype=np.float64)
            plan = plan_from_trace(
                trace, request.T_base_cam, ik, state, config, sensor_depth=request.predict.depth, home_q=home
            )
        traj = plan.trajectory
        bad = traj.unreachable_indices
        return {
            "trajectory": {
                "times": traj.times,
                "q": traj.q,
                "joint_names": list(traj.joint_names),
                "initial_opening": float(traj.initial_opening),
                "gripper_events": [e.to_json() for e in traj.gripper_events],
                "tcp_targets": np.asarray(traj.tcp_targets),
                "position_error_m": np.asarray(traj.position_error_m),
                "rotation_error_rad": np.asarray(traj.rotation_error_rad),
                "reachable": np.asarray(traj.reachable),
            },
            "ee_path": {"poses": plan.ee_path.poses, "selected_points": plan.ee_path.selection.count},
            "unreachable": [
                {
                    "index": int(i),
                    "time_s": float(traj.times[i]),
                    "position_error_m": float(traj.position_error_m[i]),
                    "rotation_error_rad": float(traj.rotation_error_rad[i]),
                }
                for i in bad
            ],
            "report": plan.report,
        }
