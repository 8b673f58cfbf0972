"""Scripted-expert success per embodiment x task family (no rendering), the corpus's yield per attempt.

    MUJOCO_GL=egl nice -n 10 .venv/bin/python benchmarks/corpus_expert_success.py --seeds 6

Prints a markdown table of successes / seeds and the median simulated frames per episode.
"""

from __future__ import annotations

import argparse
import os
import statistics

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--preset", default="tiny")
    args = p.parse_args()
    import numpy as np

    from tracegen.errors import InputError
    from tracegen.sim.config import sim_config
    from tracegen.sim.corpus.embodiments import EMBODIMENTS, embodiment
    from tracegen.sim.families import FAMILIES, make_family
    from tracegen.sim.policy import ExpertPolicy, rollout

    cfg = sim_config(args.preset)
    print("| embodiment | " + " | ".join(FAMILIES) + " | all |")
    print("|---|" + "---:|" * (len(FAMILIES) + 1))
    frames = []
    for name in EMBODIMENTS:
        cells, total = [], 0
        for fam in FAMILIES:
            ok = 0
            for seed in range(args.seeds):
                draw = embodiment(name).draw(np.random.default_rng(seed))
                try:
                    env = draw.env_class(
                        make_family(fam, draw.reach), seed, cfg, robot=draw.builder, render=False
                    )
                except InputError:
                    continue
                result = rollout(env, ExpertPolicy())
                ok += result.success
                frames.append(result.num_frames)
            cells.append(f"{ok}/{args.seeds}")
            total += ok
        print(f"| {name} | " + " | ".join(cells) + f" | {total / (args.seeds * len(FAMILIES)):.0%} |")
    print(f"\nmedian frames per episode: {statistics.median(frames):.0f}")


if __name__ == "__main__":
    main()
