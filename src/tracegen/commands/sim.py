"""``tracegen sim``: generate demonstrations, evaluate policies, look at tasks and ground truth."""

from __future__ import annotations

import argparse
import os

from tracegen.commands.common import add_config, add_device, add_out, add_set

TASKS = ("block", "ball", "brush", "clothes", "sorting")


def _common(p: argparse.ArgumentParser) -> None:
    add_config(p, "default", "sim preset (tiny, default, paper) or a YAML file")
    add_set(p, "render.width=128")
    p.add_argument("--seed", type=int, default=0, help="first episode seed (episode i uses seed + i)")


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sim_command", metavar="COMMAND", required=True)

    g = sub.add_parser("generate", help="write expert demonstration episodes (RGB-D folders + ground truth)")
    g.add_argument("--task", required=True, choices=TASKS)
    g.add_argument("--episodes", type=int, default=10)
    add_out(g, "output folder (episodes land in OUT/<task>_<seed>)", metavar="DIR")
    g.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    g.add_argument("--camera", default="fixed", choices=("fixed", "handheld"))
    _common(g)

    e = sub.add_parser("eval", help="success rate of a policy over seeded episodes (Wilson 95%% interval)")
    e.add_argument("--task", default="all", help="a task name, comma-separated names, or 'all'")
    e.add_argument(
        "--policy",
        default="",
        help="expert, no_motion, ground_truth, tracegen (needs --checkpoint), or package.module:factory; "
        "default: tracegen with --checkpoint, else expert",
    )
    e.add_argument("--checkpoint", default="", help="TraceGen checkpoint folder for --policy tracegen")
    e.add_argument(
        "--server",
        default="",
        metavar="URL",
        help="or a `tracegen serve` URL for --policy tracegen (token from $TRACEGEN_TOKEN)",
    )
    e.add_argument(
        "--replan-every", type=int, default=0, help="re-plan every k frames (tracegen policy; 0: never)"
    )
    e.add_argument(
        "--track-only",
        action="store_true",
        help="predict only the end-effector's track, without the decoder (a local --checkpoint; the plan "
        "the full prediction gives, at robot rate)",
    )
    add_device(e, "a --checkpoint's model")
    e.add_argument("--episodes", type=int, default=20)
    e.add_argument(
        "--no-render",
        action="store_true",
        help="skip image observations (only for state-based policies such as expert / no_motion)",
    )
    add_out(
        e,
        "also write the results to this JSON file",
        required=False,
        default="",
        metavar="FILE.json",
        aliases=("--json",),
    )
    e.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    e.add_argument("--save", default="", metavar="DIR", help="also write every rollout as an episode folder")
    _common(e)

    s = sub.add_parser("show", help="frames of an episode and a ground-truth trace overlay, as one PNG sheet")
    s.add_argument("--task", choices=TASKS, help="simulate a fresh expert episode of this task")
    s.add_argument("--episode", default="", help="or show a saved episode folder (from sim generate)")
    add_out(s, "PNG file to write", metavar="FILE.png")
    s.add_argument("--frames", type=int, default=6, help="frames in the sheet")
    s.add_argument("--query-frame", type=int, default=0, help="frame whose ground-truth trace is drawn")
    s.add_argument("--grid-size", type=int, default=12, help="query grid of the drawn trace")
    _common(s)

    sub.add_parser("tasks", help="list the tasks with an example instruction set")

    from tracegen.commands import corpus as corpus_cli  # light: imports nothing heavy at module level

    corpus_cli.configure(sub.add_parser("corpus", help=corpus_cli.HELP, description=corpus_cli.HELP))


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from tracegen.sim.config import sim_config

    if args.sim_command == "tasks":
        return _tasks()
    if args.sim_command == "corpus":
        from tracegen.commands import corpus as corpus_cli

        return corpus_cli.run(args)
    from tracegen.errors import InputError
    from tracegen.rundir import cap_workers

    if args.seed < 0:
        raise InputError(f"--seed: expected >= 0, got {args.seed}")
    for name in ("episodes", "frames", "grid_size"):
        if getattr(args, name, 1) < 1:
            raise InputError(f"--{name.replace('_', '-')}: expected >= 1, got {getattr(args, name)}")
    if hasattr(args, "workers"):
        args.workers = cap_workers(args.workers, args.episodes)
    config = sim_config(args.config, args.overrides)
    if args.sim_command == "generate":
        from tracegen.sim.generate import generate

        res = generate(args.task, args.episodes, args.seed, args.out, config, args.workers, args.camera)
        print(
            f"wrote {res.written} episode(s), skipped {res.skipped} finished, "
            f"expert failed on {res.failed_expert}; under {args.out}"
        )
        return 0
    if args.sim_command == "eval":
        return _eval(args, config)
    return _show(args, config)


def _tasks() -> int:
    import numpy as np

    from tracegen.sim.tasks import make_task

    for name in TASKS:
        task = make_task(name)
        rng = np.random.default_rng(0)
        instr = task.instructions(task.sample_layout(rng), rng)
        grasp = "starts grasped" if task.starts_grasped else "scripted grasp before each step"
        print(f"{name:<8} ({grasp}; {task.num_subtasks} subtask(s))")
        for text in instr:
            print(f"    {text}")
    return 0


def _eval(args, config) -> int:
    import json

    from tracegen.errors import InputError
    from tracegen.sim.eval import evaluate, format_table

    if not args.policy:
        args.policy = "tracegen" if args.checkpoint or args.server else "expert"
    if args.replan_every < 0:
        raise InputError(f"--replan-every: expected >= 0 (0: never), got {args.replan_every}")
    if args.no_render and (args.policy in ("tracegen", "ground_truth") or args.checkpoint or args.server):
        raise InputError(
            f"--no-render: policy {args.policy!r} needs image observations; drop --no-render "
            "(it is only for state-based policies such as expert / no_motion)"
        )
    from tracegen.sim.policy import PolicyOptions, policy_factory

    policy_factory(args.policy)  # a bad policy name fails before any episode runs
    if args.out and (os.path.isdir(args.out) or args.out.endswith(os.sep)):
        raise InputError(f"-o/--out {args.out}: a folder; give a file name, e.g. results.json")
    if args.checkpoint and args.server:
        raise InputError("--checkpoint/--server: pass one (a local checkpoint or a server)")
    if (args.checkpoint or args.server or args.replan_every) and args.policy != "tracegen":
        raise InputError("--checkpoint/--server/--replan-every: only for --policy tracegen")
    if args.track_only and not args.checkpoint:
        raise InputError("--track-only: only for a local model (--policy tracegen --checkpoint DIR)")
    if args.device != "cpu":
        if not args.checkpoint:
            raise InputError("--device: only for a local model (--policy tracegen --checkpoint DIR)")
        from tracegen.devices import pick_device

        pick_device(args.device)  # a missing GPU fails before any episode runs
    options = PolicyOptions(
        checkpoint=args.checkpoint,
        server=args.server,
        token=os.environ.get("TRACEGEN_TOKEN") or None,
        replan_every=args.replan_every,
        device=args.device,
        track_only=args.track_only,
    )
    names = list(TASKS) if args.task == "all" else [t.strip() for t in args.task.split(",") if t.strip()]
    unknown = [n for n in names if n not in TASKS]
    if unknown:
        raise InputError(f"--task: unknown task(s) {unknown} (known: {', '.join(TASKS)})")
    results = [
        evaluate(
            n,
            args.policy,
            args.episodes,
            args.seed,
            config,
            not args.no_render,
            workers=args.workers,
            save_dir=args.save,
            options=options,
        )
        for n in names
    ]
    print(format_table(results))
    if args.out:
        from tracegen.io import atomic_write_text

        data = [
            {
                "task": r.task,
                "policy": r.policy,
                "seeds": r.seeds,
                "successes": r.successes,
                "rate": r.rate,
                "wilson95": list(r.interval),
                "subtask_rates": r.subtask_rates(),
            }
            for r in results
        ]
        atomic_write_text(args.out, json.dumps(data, indent=1))
    return 0


def _show(args, config) -> int:
    import cv2
    import numpy as np

    from tracegen.errors import InputError
    from tracegen.io import atomic_path
    from tracegen.sim.ground_truth import SimGroundTruth

    if bool(args.task) == bool(args.episode):
        raise InputError("sim show: pass exactly one of --task or --episode")
    if not args.out.lower().endswith(".png"):
        raise InputError(f"--out {args.out}: the sheet is a PNG; give a file name ending in .png")
    if args.episode:
        from tracegen.sim.episode import read_episode

        episode = read_episode(args.episode)
        frames = list(episode.rgb)
        gt = SimGroundTruth.load(args.episode)
        title = f"{args.episode}: success={episode.meta.get('success')}; {episode.meta['instructions'][0]!r}"
    else:
        from tracegen.sim.env import SimEnv
        from tracegen.sim.policy import ExpertPolicy, rollout
        from tracegen.sim.tasks import make_task

        with SimEnv(make_task(args.task), args.seed, config) as env:
            result = rollout(env, ExpertPolicy())
            gt = SimGroundTruth.from_env(env)
            frames = [f.rgb for f in env.recording.frames]
        title = f"{args.task} seed {args.seed}: success={result.success}; {env.instructions[0]!r}"
    if not 0 <= args.query_frame < len(frames) - 1:
        raise InputError(f"--query-frame: expected 0 <= frame < {len(frames) - 1}, got {args.query_frame}")
    trace = gt.trace(args.query_frame, grid_size=args.grid_size)
    picks = np.linspace(0, len(frames) - 1, max(1, args.frames)).astype(int)
    tiles = [frames[i].copy() for i in picks]
    overlay = frames[args.query_frame].copy()
    px = trace.to_pixels()
    moving = np.linalg.norm(px[:, -1] - px[:, 0], axis=-1) > 1.0
    for n in np.nonzero(moving)[0]:
        pts = np.rint(px[n, trace.valid]).astype(np.int32)
        cv2.polylines(overlay, [pts.reshape(-1, 1, 2)], False, (255, 60, 60), 1, cv2.LINE_AA)
        cv2.circle(overlay, tuple(int(x) for x in pts[0]), 1, (255, 255, 0), -1)
    sheet = np.concatenate([*tiles, overlay], axis=1)
    with atomic_path(args.out) as tmp:
        if not cv2.imwrite(str(tmp), sheet[..., ::-1]):
            raise InputError(f"--out {args.out}: cannot write the PNG")
    print(f"{title}; wrote {args.out} ({int(moving.sum())} moving points drawn on frame {args.query_frame})")
    return 0
