"""The paper's published figures that ``tracegen bench`` prints beside its own (real FR3, 10 trials each).

Success counts are (successes, trials) per task; rates in [0, 1]; TraceForge errors in cm.
"""

from __future__ import annotations

TRIALS = 10

# Table 1: few-shot warm-up (Clothes, Ball, Brush, Block), keyed by (demonstrations, initialisation)
WARMUP: dict[tuple[int, str], dict[str, int]] = {
    (5, "scratch"): {"clothes": 10, "ball": 0, "brush": 0, "block": 0},
    (5, "pretrained"): {"clothes": 10, "ball": 6, "brush": 8, "block": 8},
    (15, "scratch"): {"clothes": 10, "ball": 0, "brush": 0, "block": 2},
    (15, "pretrained"): {"clothes": 10, "ball": 9, "brush": 8, "block": 6},
}
WARMUP_OVERALL: dict[tuple[int, str], float] = {
    (5, "scratch"): 0.25,
    (5, "pretrained"): 0.80,
    (15, "scratch"): 0.30,
    (15, "pretrained"): 0.825,
}

# §5.3: human -> robot, 5 hand-held phone videos per task (overall only; from scratch fails everything)
HUMAN_OVERALL: dict[str, float] = {"pretrained": 0.675, "scratch": 0.0}

# Table 2: pretraining source (ball, block only), 5-video warm-up
ABLATION: dict[str, dict[str, int]] = {
    "none": {"ball": 0, "block": 0},
    "hand": {"ball": 3, "block": 2},  # SSV2 (human hands)
    "robots": {"ball": 4, "block": 5},  # Agibot (robots)
    "full": {"ball": 6, "block": 8},  # TraceForge-123K (cross-embodiment)
}
ABLATION_OVERALL: dict[str, float] = {"none": 0.0, "hand": 0.25, "robots": 0.45, "full": 0.70}
ABLATION_SOURCES_IN_PAPER = {
    "none": "from scratch",
    "hand": "SSV2",
    "robots": "Agibot",
    "full": "TraceForge-123K",
}

# Table 3: long-horizon sorting, per-step success (left trash, pink block, blue block, right trash)
SORTING: dict[str, tuple[float, ...]] = {"pretrained": (0.8, 0.8, 0.8, 0.8), "scratch": (1.0, 0.8, 0.5, 0.4)}

# Appendix: TraceForge end-effector end-point error (9 real teleoperated episodes), cm per axis
FORGE_MEAN_CM = (1.66, 1.79, 2.26)
FORGE_STD_CM = (0.82, 1.82, 2.69)

# §5: speed is given relative to other world models only
SPEED_NOTE = "3.8x faster than trace-generation baselines, over 50x faster than video-generation world models"

__all__ = [
    "ABLATION",
    "ABLATION_OVERALL",
    "FORGE_MEAN_CM",
    "FORGE_STD_CM",
    "HUMAN_OVERALL",
    "SORTING",
    "SPEED_NOTE",
    "TRIALS",
    "WARMUP",
    "WARMUP_OVERALL",
]
