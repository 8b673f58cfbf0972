"""Typed config of the cross-embodiment corpus, with presets ``tiny`` (tests), ``default`` and ``paper``.

Weights are ``(name, weight)`` pairs (YAML: lists of two-element lists; overrides ``key=value`` replace a
whole field). Resolutions are ``(width, height)`` pairs drawn uniformly per episode; the camera's field
of view is drawn per episode by its rig, so intrinsics vary too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from tracegen.config import resolve
from tracegen.errors import ConfigError

Weights = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class CorpusConfig:
    """How a corpus is mixed and generated.

    embodiments / cameras / tasks: sampling weights.  egocentric_for: embodiments that may get the
    egocentric (head) camera (a head view from behind an arm's base would look through the arm).
    resolutions: (width, height) choices.  sim_preset: the simulation suite preset (physics, render
    defaults).  max_attempts: an episode whose expert fails is redrawn with a new seed up to this many
    times (failed episodes are written only if ``keep_failed``).  seed: the corpus plan seed.
    """

    embodiments: Weights = (("fr3", 1.0), ("ur5e", 1.0), ("small_arm", 1.0), ("bimanual", 1.0), ("hand", 2.0))
    cameras: Weights = (("fixed", 2.0), ("handheld", 1.5), ("egocentric", 1.0))
    tasks: Weights = (
        ("place_region", 1.0),
        ("place_container", 1.0),
        ("push", 1.0),
        ("stack", 1.0),
        ("drawer", 1.0),
        ("pour", 1.0),
        ("wipe", 1.0),
    )
    egocentric_for: tuple[str, ...] = ("hand",)
    resolutions: tuple[tuple[int, int], ...] = ((160, 120), (128, 128), (192, 144), (144, 192))
    sim_preset: str = "default"
    max_attempts: int = 3
    keep_failed: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        for field_name in ("embodiments", "cameras", "tasks"):
            pairs = getattr(self, field_name)
            if not pairs or any(len(p) != 2 or float(p[1]) < 0 for p in pairs):
                raise ConfigError(f"corpus.{field_name}: expected (name, weight >= 0) pairs, got {pairs}")
            if sum(float(p[1]) for p in pairs) <= 0:
                raise ConfigError(f"corpus.{field_name}: weights sum to 0")
        if not self.resolutions or any(len(r) != 2 or min(r) < 8 for r in self.resolutions):
            raise ConfigError(
                f"corpus.resolutions: expected (width, height) pairs >= 8, got {self.resolutions}"
            )
        if self.max_attempts < 1:
            raise ConfigError(f"corpus.max_attempts: expected >= 1, got {self.max_attempts}")


@dataclass(frozen=True)
class SplitConfig:
    """The human -> robot split (paper §5): per evaluation task, ``human_videos`` hand-stand-in videos
    (hand-held camera, restyled background) and ``robot_demos`` FR3 warm-up demonstrations whose layouts
    differ from the evaluation layouts (seeds ``[0, eval_seed_count)`` of ``tracegen sim eval``) by at
    least ``min_layout_distance_m``. Seeds of the split start at ``seed_offset``; at most
    ``max_candidates_per_demo`` x ``robot_demos`` seeds are tried per task (brush layouts lie close
    together: about 1 in 120 is 2 cm from all 1000 evaluation layouts, and 15 take 2006 tries:
    ``benchmarks/split_search.py``)."""

    tasks: tuple[str, ...] = ("block", "ball", "brush", "clothes")
    human_videos: int = 5
    robot_demos: int = 5
    eval_seed_count: int = 1000
    min_layout_distance_m: float = 0.02
    max_candidates_per_demo: int = 2000
    seed_offset: int = 10_000_000
    sim_preset: str = "default"
    resolution: tuple[int, int] = (256, 256)


def _tiny() -> CorpusConfig:
    return replace(CorpusConfig(), sim_preset="tiny", resolutions=((64, 64), (80, 60), (60, 80)))


def _default() -> CorpusConfig:
    return CorpusConfig()


def _paper() -> CorpusConfig:
    return replace(CorpusConfig(), sim_preset="paper", resolutions=((384, 384), (320, 240), (256, 256)))


CORPUS_PRESETS: dict[str, Callable[[], CorpusConfig]] = {"tiny": _tiny, "default": _default, "paper": _paper}


def resolve_config(
    name_or_path: str = "default", overrides: tuple[str, ...] | list[str] = ()
) -> CorpusConfig:
    """A preset by name or a YAML path, then ``key=value`` overrides."""
    return resolve(CorpusConfig, CORPUS_PRESETS, name_or_path, list(overrides))


def parse_weights(text: str) -> Weights:
    """``"fr3=1,hand=2"`` -> (("fr3", 1.0), ("hand", 2.0)); raises ConfigError on a bad item."""
    out = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, value = part.partition("=")
        try:
            weight = float(value) if sep else 1.0
        except ValueError:
            raise ConfigError(f"weights: {part!r} is not NAME=NUMBER") from None
        out.append((name.strip(), weight))
    if not out:
        raise ConfigError(f"weights: nothing in {text!r}")
    return tuple(out)


corpus_config = resolve_config
"""The older name of :func:`resolve_config` (every part's preset resolver has that one name)."""
