"""What forging produced: one :class:`EpisodeResult` per episode, one :class:`ForgeSummary` per run."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any


@dataclass
class EpisodeResult:
    """What one episode produced: rows, rejected windows by reason, timings, or an error."""

    episode_id: str
    kind: str = ""
    rows: list[dict[str, Any]] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    frames: int = 0
    windows: int = 0
    seconds: dict[str, float] = field(default_factory=dict)
    instruction_sources: dict[str, int] = field(default_factory=dict)
    instruction_errors: list[str] = field(default_factory=list)
    backend: str = ""


@dataclass
class ForgeSummary:
    """The one summary a run prints at the end."""

    output: str
    episodes_total: int = 0
    episodes_resumed: int = 0
    episodes_written: int = 0
    episodes_without_samples: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)
    samples: int = 0
    samples_with_depth: int = 0
    windows: int = 0
    frames: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    instruction_sources: Counter[str] = field(default_factory=Counter)
    instruction_errors: list[str] = field(default_factory=list)
    stage_seconds: Counter[str] = field(default_factory=Counter)
    seconds: float = 0.0
    engine: str = "local"
    workers: int = 1
    damaged_shards: list[str] = field(default_factory=list)

    def add(self, result: EpisodeResult) -> None:
        self.frames += result.frames
        self.windows += result.windows
        self.stage_seconds.update(result.seconds)
        if result.error is not None:
            self.failed.append((result.episode_id, result.error))
            return
        self.rejected.update(result.rejected)
        self.instruction_sources.update(result.instruction_sources)
        self.instruction_errors.extend(result.instruction_errors)
        if result.rows:
            self.episodes_written += 1
            self.samples += len(result.rows)
            self.samples_with_depth += sum(bool(r["has_depth"]) for r in result.rows)
        else:
            self.episodes_without_samples += 1

    def lines(self) -> list[str]:
        share = self.samples_with_depth / self.samples if self.samples else 0.0
        rejected = ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items())) or "none"
        out = [
            f"forged {self.output}: {self.episodes_written} episode(s) written, {self.samples} triplet(s) "
            f"({share:.0%} with depth), {self.episodes_without_samples} episode(s) without samples, "
            f"{self.episodes_resumed} already done, {len(self.failed)} failed; "
            f"{self.frames} frames, {self.windows} windows in {self.seconds:.1f} s "
            f"({self.engine}, {self.workers} worker(s))",
            f"rejected: {rejected}",
        ]
        if self.instruction_sources:
            out.append(
                "instructions: " + ", ".join(f"{k} {v}" for k, v in sorted(self.instruction_sources.items()))
            )
        for line in self.damaged_shards:
            out.append(f"damaged shard {line}")
        for episode, error in self.failed:
            out.append(f"failed {episode}: {error}")
        for error in self.instruction_errors[:5]:
            out.append(f"instruction fallback: {error}")
        return out
