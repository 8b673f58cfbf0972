"""TraceGen as a ``tracegen sim eval`` policy: observe -> predict a trace -> execute it, re-planning
every k frames if asked.

:class:`TracePolicy` turns any trace source into a :class:`tracegen.sim.policy.Policy`:
:class:`ModelPredictor` runs a TraceGen checkpoint on the observation (several samples, the medoid is
executed); :class:`ExpertTracePredictor` is a privileged reference that replays the exact ground-truth
trace of the scripted expert's episode with the same seed, which isolates control from prediction.

The policy is never given the environment: at reset it gets a :class:`tracegen.sim.policy.EpisodeInfo`
(the task's name, the seed, the frame rate and the robot's description and robot-only model, from which
it builds its IK), then observations (images, camera, joint state, its own gripper command). It never
reads object state. ``keep_gripper_tasks`` names tasks whose tool stays in the hand (a brush); like a
real operator the evaluator says so per task.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from tracegen.control.config import ControlConfig
from tracegen.errors import ConfigError, InputError
from tracegen.trace import Trace, TraceSpec


class TracePredictor(Protocol):
    """Anything that gives a trace for an observation (``reset`` is called once per episode with the
    episode's :class:`tracegen.sim.policy.EpisodeInfo`)."""

    name: str

    def reset(self, episode: Any) -> None: ...

    def predict(self, observation: Any) -> Trace: ...


@dataclass(frozen=True)
class PolicyConfig:
    """How the policy acts.

    replan_every_frames: 0 executes each plan fully (open loop per subtask); k > 0 executes k frames,
        then observes and predicts again (at most ``max_replans`` times per subtask; the last plan runs
        to its end).
    keep_gripper_tasks: task names whose held tool is never released (gripper mode ``keep``).
    """

    control: ControlConfig = field(default_factory=ControlConfig)
    replan_every_frames: int = 0
    max_replans: int = 2
    keep_gripper_tasks: tuple[str, ...] = ("brush",)


def medoid(traces: list[Trace]) -> int:
    """Index of the sample with the smallest summed distance (mean 2D point distance) to the others."""
    if len(traces) == 1:
        return 0
    stack = np.stack([t.uvz[..., :2].astype(np.float64) for t in traces])  # (S, N, L+1, 2)
    d = np.array([[np.linalg.norm(a - b, axis=-1).mean() for b in stack] for a in stack])
    return int(d.sum(axis=1).argmin())


class ModelPredictor:
    """A TraceGen checkpoint (or an in-memory model) predicting from the observation's RGB-D.

    A :class:`~tracegen.model.TraceGen` runs through a :class:`~tracegen.model.pipeline.TraceGenPipeline`
    with its text cache (the instruction's frozen text tokens are computed once per instruction, as a
    re-planning robot repeats it); anything else with ``predict`` is called as it is.

    track_only: predict only the end-effector's own track (a model with ``fusion.ee_track``), without the
        decoder: one trace per observation whose grid is not sampled (``pipeline.track_only_trace``), so
        ``num_samples``, ``steps``, ``sampler``, ``guidance`` and ``seed`` do not apply. The controller
        follows the track either way (``selection.use_ee_track``), so the plan is the one the full
        prediction's medoid gives, at a fraction of the cost (docs/performance.md).
    """

    name = "tracegen"

    def __init__(
        self,
        model: Any,
        num_samples: int = 4,
        steps: int | None = None,
        sampler: str | None = None,
        guidance: float | None = None,
        seed: int = 0,
        use_depth: bool = True,
        track_only: bool = False,
    ) -> None:
        from tracegen.model import TraceGen
        from tracegen.model.pipeline import TraceGenPipeline

        self.model = model
        self.num_samples = num_samples
        self.steps = steps
        self.sampler = sampler
        self.guidance = guidance
        self.seed = seed
        self.use_depth = use_depth
        self.track_only = track_only
        self._runner = model
        if isinstance(model, TraceGen):
            if track_only and model.ee_head is None:
                raise ConfigError("track_only: the model has no end-effector head (fusion.ee_track)")
            self._runner = TraceGenPipeline(model)
        self._calls = 0

    @classmethod
    def from_pretrained(cls, checkpoint: str, device: str = "cpu", **kwargs: Any) -> ModelPredictor:
        """The checkpoint folder loaded on ``device`` (``cpu``, ``cuda``, ``auto``, ...)."""
        from tracegen.devices import pick_device
        from tracegen.model import TraceGen

        return cls(TraceGen.from_pretrained(checkpoint, device=pick_device(device)), **kwargs)

    def reset(self, episode: Any) -> None:
        self._calls = 0

    def predict(self, observation: Any) -> Trace:
        import torch

        depth = observation.depth if self.use_depth else None
        with torch.no_grad():
            if self.track_only:
                traces = self._runner.predict(
                    observation.rgb, depth, observation.instruction, K=observation.K, track_only=True
                )
            else:
                traces = self._runner.predict(
                    observation.rgb,
                    depth,
                    observation.instruction,
                    K=observation.K,
                    num_samples=self.num_samples,
                    steps=self.steps,
                    sampler=self.sampler,
                    guidance=self.guidance,
                    seed=self.seed + self._calls,
                )
        self._calls += 1
        return traces[medoid(traces)]


class ExpertTracePredictor:
    """Privileged reference: the ground-truth trace of the scripted expert's episode (same task, seed,
    config), one per subtask, with the query frame where the subtask starts."""

    name = "gt_trace"

    def __init__(self, grid_size: int = TraceSpec.grid_size, horizon: int = TraceSpec.horizon) -> None:
        self.grid_size = grid_size
        self.horizon = horizon
        self._traces: list[Trace] = []

    def reset(self, episode: Any) -> None:
        self._traces = expert_ground_truth_traces(
            episode.task, episode.seed, episode.sim_config, self.grid_size, self.horizon
        )

    def predict(self, observation: Any) -> Trace:
        if observation.subtask >= len(self._traces):
            raise InputError(f"ground truth: no trace for subtask {observation.subtask}")
        return self._traces[observation.subtask]


def expert_ground_truth_traces(
    task_name: str,
    seed: int,
    config: Any,
    grid_size: int = TraceSpec.grid_size,
    horizon: int = TraceSpec.horizon,
) -> list[Trace]:
    """Run the scripted expert on (task, seed) and return each subtask's ground-truth trace, queried at the
    frame where the policy would start acting (after the scripted set-up) and ending with the subtask."""
    from tracegen.sim.env import SimEnv
    from tracegen.sim.ground_truth import SimGroundTruth
    from tracegen.sim.tasks import make_task

    with SimEnv(make_task(task_name), seed, config, render=True, record=True) as env:
        starts, ends = [], []
        for k in range(env.task.num_subtasks):
            env.subtask = k
            env.task.before_subtask(env, k)
            starts.append(env.recording.num_frames - 1)
            env.execute(env.task.expert(env, k))
            env.hold(0.2)
            ends.append(env.recording.num_frames)
        gt = SimGroundTruth.from_env(env)
    return [
        gt.trace(q, grid_size, horizon, retarget=True, end_frame=e) for q, e in zip(starts, ends, strict=True)
    ]


class TracePolicy:
    """observe -> predict -> plan (depth rescaling, EE path, timing, IK) -> the simulator's trajectory."""

    def __init__(
        self, predictor: TracePredictor, config: PolicyConfig | None = None, name: str | None = None
    ) -> None:
        self.predictor = predictor
        self.config = config or PolicyConfig()
        self.name = name or predictor.name
        self._fps: float | None = None
        self._ik: Any = None
        self._calls: dict[int, int] = {}
        self._done: set[int] = set()
        self.history: list[dict[str, Any]] = []

    @property
    def plans(self) -> list[Any]:
        """The execution plans of this episode, in order."""
        return [h["plan"] for h in self.history]

    def reset(self, episode: Any) -> None:
        """Start an episode (a :class:`tracegen.sim.policy.EpisodeInfo`): IK on the robot alone."""
        from dataclasses import replace

        from tracegen.robots.ik import MinkIK

        self._fps = float(episode.fps)
        self._ik = MinkIK.from_robot_model(episode.robot, self.config.control.ik)
        self._calls = {}
        self._done = set()
        self.history = []
        control = self.config.control
        if episode.task in self.config.keep_gripper_tasks:
            control = replace(control, gripper=replace(control.gripper, mode="keep"))
        self._control = control
        self.predictor.reset(episode)

    def act(self, observation: Any) -> Any:
        from tracegen.control.plan import RobotState, plan_from_trace

        if self._fps is None:
            raise InputError("TracePolicy.act called before reset")
        k = observation.subtask
        if k in self._done:
            return None
        calls = self._calls.get(k, 0)
        self._calls[k] = calls + 1
        trace = self.predictor.predict(observation)
        # The robot's own gripper command (not object state): closed below 0.5.
        state = RobotState(np.asarray(observation.q, float), float(observation.opening))
        plan = plan_from_trace(
            trace, observation.T_base_cam, self._ik, state, self._control, sensor_depth=observation.depth
        )
        self.history.append({"observation": observation, "trace": trace, "plan": plan})
        sim_traj = plan.trajectory.to_sim(self._fps)
        every = self.config.replan_every_frames
        if every > 0 and calls < self.config.max_replans and sim_traj.num_steps > every:
            from tracegen.sim.trajectory import JointTrajectory

            return JointTrajectory(sim_traj.q[:every], sim_traj.opening[:every], (("trace", 0, every),))
        self._done.add(k)
        return sim_traj


def ground_truth_policy(options: Any = None) -> TracePolicy:
    """The registered ``ground_truth`` policy (``tracegen sim eval --policy ground_truth``): expert GT
    traces executed through control."""
    return TracePolicy(ExpertTracePredictor())


def tracegen_policy(options: Any) -> TracePolicy:
    """The registered ``tracegen`` policy from :class:`tracegen.sim.policy.PolicyOptions`: a checkpoint
    folder (loaded here, once, on ``device``) or a ``tracegen serve`` URL (with its token), and
    ``replan_every``; a local checkpoint predicts track-only (:class:`ModelPredictor`) with ``track_only``
    (``tracegen sim eval --track-only``)."""
    checkpoint = getattr(options, "checkpoint", "")
    server = getattr(options, "server", "")
    if not checkpoint and not server:
        raise InputError("policy tracegen: needs a checkpoint folder (--checkpoint) or a server (--server)")
    if checkpoint and server:
        raise InputError("policy tracegen: pass one of a checkpoint and a server, not both")
    if server:
        from tracegen.control.remote import RemotePredictor

        predictor: TracePredictor = RemotePredictor.from_url(server, options.token or None)
    else:
        predictor = ModelPredictor.from_pretrained(
            checkpoint,
            getattr(options, "device", "cpu"),
            track_only=bool(getattr(options, "track_only", False)),
        )
    return TracePolicy(predictor, PolicyConfig(replan_every_frames=int(options.replan_every)))
