"""``tracegen sim corpus``: the cross-embodiment corpus, the human->robot split, or a check of a corpus.

Mounted by :mod:`tracegen.commands.sim`; heavy imports happen in :func:`run`.
"""

from __future__ import annotations

import argparse
import os

from tracegen.commands.common import add_config, add_out, add_set

HELP = "generate the cross-embodiment pretraining corpus (or the human->robot split, or check a corpus)"


def configure(parser: argparse.ArgumentParser) -> None:
    add_out(parser, "output folder (episodes land in OUT/<index>_<emb>_<task>_<cam>)", metavar="DIR")
    parser.add_argument("--episodes", type=int, default=100, help="number of planned episodes")
    parser.add_argument("--workers", type=int, default=1, help="parallel worker processes")
    add_config(
        parser, "default", "corpus preset (tiny, default, paper) or a YAML file", aliases=("--preset",)
    )
    parser.add_argument("--seed", type=int, default=None, help="corpus plan seed (default: the preset's)")
    parser.add_argument(
        "--embodiments", default="", help="weights, e.g. fr3=1,ur5e=1,small_arm=1,bimanual=1,hand=2"
    )
    parser.add_argument("--cameras", default="", help="weights, e.g. fixed=2,handheld=1.5,egocentric=1")
    parser.add_argument("--tasks", default="", help="weights, e.g. place_region=1,push=1,pour=0.5")
    add_set(parser, "max_attempts=5")
    parser.add_argument(
        "--split",
        action="store_true",
        help="write the human->robot split (5 hand videos + 5 FR3 demos per eval task)",
    )
    parser.add_argument(
        "--check", action="store_true", help="only check OUT for held-out layouts and print its summary"
    )
    parser.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dataclasses import replace

    from tracegen.errors import InputError
    from tracegen.rundir import cap_workers
    from tracegen.sim.corpus.checks import check_corpus
    from tracegen.sim.corpus.config import SplitConfig, corpus_config, parse_weights
    from tracegen.sim.corpus.summary import corpus_episodes, write_summary

    if args.check:
        if not corpus_episodes(args.out):
            raise InputError(f"--check {args.out}: no finished episode (meta.json) in this folder")
        problems = check_corpus(args.out)
        print(write_summary(args.out))
        for p in problems:
            print(f"HELD-OUT VIOLATION {p}")
        print(f"held-out check: {len(problems)} violation(s)")
        return 1 if problems else 0
    if args.split:
        from tracegen.sim.corpus.split import build_split

        card = build_split(args.out, SplitConfig(), progress=not args.no_progress)
        for part in ("human", "robot_warmup"):
            for task, rows in card[part].items():
                ok = sum(bool(r.get("success", True)) for r in rows)
                print(f"{part:13s} {task:8s} episodes {len(rows)} expert success {ok}/{len(rows)}")
        return 0
    config = corpus_config(args.config, args.overrides)
    for field_name in ("embodiments", "cameras", "tasks"):
        text = getattr(args, field_name)
        if text:
            config = replace(config, **{field_name: parse_weights(text)})
    if args.seed is not None:
        if args.seed < 0:
            raise InputError(f"--seed: expected >= 0, got {args.seed}")
        config = replace(config, seed=args.seed)
    args.workers = cap_workers(args.workers, args.episodes if args.episodes >= 1 else None)
    from tracegen.sim.corpus.generate import generate_corpus

    if args.episodes < 1:
        raise InputError(f"--episodes: expected >= 1, got {args.episodes}")
    result = generate_corpus(args.out, args.episodes, config, args.workers, progress=not args.no_progress)
    print(write_summary(args.out))
    print(
        f"planned {result.planned}, written {result.written}, skipped (already done) {result.skipped}, "
        f"dropped after {config.max_attempts} attempts {result.dropped}; {result.seconds:.1f} s, "
        f"{result.episodes_per_minute:.1f} episodes/min with {args.workers} worker(s)"
    )
    reasons = sorted({r["dropped_reason"] for r in result.rows if not r["written"]})
    for text in reasons[:5]:
        print(f"  dropped because: {text}")
    problems = check_corpus(args.out)
    print(f"held-out check: {len(problems)} violation(s)")
    return 1 if problems else 0
