"""A TraceGen model behind ``tracegen serve`` as a trace predictor for :class:`TracePolicy`.

:class:`RemotePredictor` sends each observation to the server and executes the medoid of the samples,
with the same seed sequence as :class:`~tracegen.control.policy.ModelPredictor`, so a closed loop against a
server matches the same loop run in-process (up to floating-point batching order).
"""

from __future__ import annotations

from typing import Any

from tracegen.control.policy import medoid
from tracegen.trace import Trace


class RemotePredictor:
    """Predicts through a :class:`tracegen.client.TraceGenClient` (or anything with ``predict_samples``)."""

    name = "tracegen"

    def __init__(
        self,
        client: Any,
        num_samples: int = 4,
        steps: int | None = None,
        sampler: str | None = None,
        guidance: float | None = None,
        seed: int = 0,
        use_depth: bool = True,
    ) -> None:
        self.client = client
        self.num_samples = num_samples
        self.steps = steps
        self.sampler = sampler
        self.guidance = guidance
        self.seed = seed
        self.use_depth = use_depth
        self._calls = 0

    @classmethod
    def from_url(cls, url: str, token: str | None = None, **kwargs: Any) -> RemotePredictor:
        from tracegen.client import TraceGenClient

        return cls(TraceGenClient(url, token), **kwargs)

    def reset(self, episode: Any) -> None:
        self._calls = 0

    def predict(self, observation: Any) -> Trace:
        depth = observation.depth if self.use_depth else None
        answer = self.client.predict_samples(
            observation.rgb,
            observation.instruction,
            depth=depth,
            depth_unit="m",
            K=observation.K,
            samples=self.num_samples,
            steps=self.steps,
            sampler=self.sampler,
            guidance=self.guidance,
            seed=self.seed + self._calls,
        )
        self._calls += 1
        return answer.traces[medoid(answer.traces)]
