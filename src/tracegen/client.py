"""A small client for ``tracegen serve``: numpy + the standard library (+ msgpack when installed).

    from tracegen.client import TraceGenClient

    client = TraceGenClient("http://gpu-box:8000", token="...")
    trace = client.predict(rgb, "put the block on the plate", depth=depth_m, K=K, samples=4, seed=0)

``predict`` returns the medoid :class:`~tracegen.trace.Trace` of the samples; ``predict_samples`` all of
them with the server's disagreement and timing; ``plan`` also the joint trajectory. Connection failures
and 503 (busy / not ready) are retried with exponential back-off; a 4xx raises
:class:`RequestRejectedError` with the server's one-line reason; other failures :class:`ServerError`.
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tracegen.errors import InputError, TracegenError
from tracegen.serve.wire import JSON, MSGPACK, dumps, encode_array, have_msgpack, loads, trace_from_wire
from tracegen.trace import Trace

RETRY_STATUS = (503,)


class RequestRejectedError(InputError):
    """The server refused the request (4xx); ``status`` and ``field`` say why."""

    def __init__(self, status: int, message: str, field: str | None = None) -> None:
        super().__init__(f"server rejected the request ({status}): {message}")
        self.status, self.field = status, field


class ServerError(TracegenError):
    """The server failed (5xx) or could not be reached after the retries."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


@dataclass
class RemotePrediction:
    """All sampled traces, the index of the medoid, the server's disagreement and timing fields."""

    traces: list[Trace]
    medoid: int
    disagreement: dict[str, Any]
    timing: dict[str, Any]

    @property
    def trace(self) -> Trace:
        return self.traces[self.medoid]


@dataclass
class RemotePlan:
    """A ``plan`` answer: the prediction, the trajectory, unreachable waypoints, the planning report."""

    prediction: RemotePrediction
    trajectory: Any  # tracegen.control.trajectory.RobotTrajectory
    ee_poses: np.ndarray
    unreachable: list[dict[str, Any]] = field(default_factory=list)
    report: dict[str, Any] = field(default_factory=dict)


class TraceGenClient:
    """Calls a ``tracegen serve`` server at ``url`` (``http://host:port``).

    token: the server's bearer token (None when it has none).  timeout_s: per HTTP call.  retries: extra
    attempts after a connection error or a 503, waiting ``backoff_s * 2**attempt`` seconds before each.
    use_msgpack: None picks msgpack when installed, else JSON (base64 arrays).
    """

    def __init__(
        self,
        url: str,
        token: str | None = None,
        timeout_s: float = 120.0,
        retries: int = 3,
        backoff_s: float = 0.25,
        use_msgpack: bool | None = None,
    ) -> None:
        if not url.startswith(("http://", "https://")):
            raise InputError(f"url: expected http://host:port, got {url!r}")
        self.url = url.rstrip("/")
        if self.url.endswith("/v1"):
            self.url = self.url[: -len("/v1")]
        self.token = token or None
        self.timeout_s = timeout_s
        self.retries = retries
        self.backoff_s = backoff_s
        self.media = MSGPACK if (have_msgpack() if use_msgpack is None else use_msgpack) else JSON

    # ------------------------------------------------------------------ HTTP

    def _call(
        self, method: str, path: str, body: dict[str, Any] | None = None, retries: int | None = None
    ) -> dict[str, Any]:
        retries = self.retries if retries is None else retries
        data = None if body is None else dumps(body, self.media)
        headers = {"Accept": self.media}
        if data is not None:
            headers["Content-Type"] = self.media
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        url = f"{self.url}/v1/{path}"
        for attempt in range(retries + 1):
            request = urllib.request.Request(url, data=data, headers=headers, method=method)
            try:
                with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                    return self._decode(response.read(), response.headers.get("Content-Type", ""))
            except urllib.error.HTTPError as err:
                status, payload = err.code, self._error_payload(err)
                if status in RETRY_STATUS and attempt < retries:
                    time.sleep(self.backoff_s * 2**attempt)
                    continue
                message = str(payload.get("error") or err.reason)
                if 400 <= status < 500:
                    raise RequestRejectedError(status, message, payload.get("field")) from None
                raise ServerError(f"{url}: server error {status}: {message}", status) from None
            except (urllib.error.URLError, ConnectionError) as err:
                reason = getattr(err, "reason", err)
                retriable = isinstance(reason, ConnectionError) or isinstance(err, ConnectionError)
                if retriable and attempt < retries:
                    time.sleep(self.backoff_s * 2**attempt)
                    continue
                raise ServerError(f"{url}: cannot reach the server ({reason})") from None
            except TimeoutError:
                raise ServerError(f"{url}: no answer within {self.timeout_s} s") from None
        raise AssertionError("unreachable")

    @staticmethod
    def _decode(raw: bytes, content_type: str) -> dict[str, Any]:
        return loads(raw, content_type or JSON)

    @staticmethod
    def _error_payload(err: urllib.error.HTTPError) -> dict[str, Any]:
        try:
            return loads(err.read(), err.headers.get("Content-Type", JSON))
        except (InputError, OSError, json.JSONDecodeError):
            return {}

    # ------------------------------------------------------------------ endpoints

    def health(self) -> dict[str, Any]:
        return self._call("GET", "health")

    def ready(self) -> bool:
        """Whether the server answers ``ready`` (False while it starts or when unreachable)."""
        try:
            return bool(self._call("GET", "ready", retries=0).get("ready"))
        except (ServerError, RequestRejectedError):
            return False

    def card(self) -> dict[str, Any]:
        """The model card: version, config digest, trace spec, normalisation, defaults, limits."""
        return self._call("GET", "card")

    def _predict_body(
        self,
        rgb: np.ndarray,
        instruction: str,
        depth: np.ndarray | None,
        depth_unit: str | float,
        K: np.ndarray | None,
        samples: int,
        steps: int | None,
        sampler: str | None,
        guidance: float | None,
        seed: int,
    ) -> dict[str, Any]:
        body: dict[str, Any] = {
            "rgb": encode_array(np.asarray(rgb), True),
            "instruction": instruction,
            "samples": int(samples),
            "seed": int(seed),
        }
        if depth is not None:
            body["depth"] = encode_array(np.asarray(depth), True)
            body["depth_unit"] = depth_unit
        if K is not None:
            body["K"] = encode_array(np.asarray(K, dtype=np.float64), True)
        for name, value in (("steps", steps), ("sampler", sampler), ("guidance", guidance)):
            if value is not None:
                body[name] = value
        return body

    @staticmethod
    def _prediction(answer: dict[str, Any]) -> RemotePrediction:
        traces = [trace_from_wire(t, f"traces[{i}]") for i, t in enumerate(answer["traces"])]
        return RemotePrediction(traces, int(answer["medoid"]), answer["disagreement"], answer["timing"])

    def predict_samples(
        self,
        rgb: np.ndarray,
        instruction: str,
        depth: np.ndarray | None = None,
        depth_unit: str | float = "m",
        K: np.ndarray | None = None,
        samples: int = 1,
        steps: int | None = None,
        sampler: str | None = None,
        guidance: float | None = None,
        seed: int = 0,
    ) -> RemotePrediction:
        """Every sampled trace. rgb (H, W, 3) uint8; depth (H, W) in ``depth_unit`` (default metres, 0 or
        NaN = missing) or None for 2D traces; K (3, 3) pixels, required with depth."""
        body = self._predict_body(
            rgb, instruction, depth, depth_unit, K, samples, steps, sampler, guidance, seed
        )
        return self._prediction(self._call("POST", "predict", body))

    def predict(self, rgb: np.ndarray, instruction: str, **kwargs: Any) -> Trace:
        """The medoid trace of ``samples`` samples (arguments as :meth:`predict_samples`)."""
        return self.predict_samples(rgb, instruction, **kwargs).trace

    def plan(
        self,
        rgb: np.ndarray,
        instruction: str,
        depth: np.ndarray,
        K: np.ndarray,
        T_base_cam: np.ndarray,
        q: np.ndarray | None = None,
        opening: float = 1.0,
        depth_unit: str | float = "m",
        control: str = "default",
        control_overrides: Sequence[str] = (),
        samples: int = 1,
        steps: int | None = None,
        sampler: str | None = None,
        guidance: float | None = None,
        seed: int = 0,
    ) -> RemotePlan:
        """Predict, then plan the medoid trace for the server's FR3: T_base_cam (4, 4) camera -> base,
        q (7,) radians at the query frame (None: home pose), gripper ``opening`` in [0, 1]."""
        from tracegen.control.trajectory import GripperEvent, RobotTrajectory
        from tracegen.serve.wire import decode_array

        body = self._predict_body(
            rgb, instruction, depth, depth_unit, K, samples, steps, sampler, guidance, seed
        )
        body["T_base_cam"] = encode_array(np.asarray(T_base_cam, dtype=np.float64), True)
        if q is not None:
            body["q"] = encode_array(np.asarray(q, dtype=np.float64), True)
        body.update(opening=float(opening), control=control, control_overrides=list(control_overrides))
        answer = self._call("POST", "plan", body)
        t = answer["plan"]["trajectory"]
        arrays = {
            k: decode_array(t[k], k)
            for k in ("times", "q", "tcp_targets", "position_error_m", "rotation_error_rad", "reachable")
        }
        trajectory = RobotTrajectory(
            times=arrays["times"],
            q=arrays["q"],
            joint_names=list(t["joint_names"]),
            gripper_events=[
                GripperEvent(e["time_s"], e["action"], e["opening"]) for e in t["gripper_events"]
            ],
            initial_opening=float(t["initial_opening"]),
            tcp_targets=arrays["tcp_targets"],
            position_error_m=arrays["position_error_m"],
            rotation_error_rad=arrays["rotation_error_rad"],
            reachable=arrays["reachable"].astype(bool),
            meta={"report": answer["plan"]["report"]},
        )
        return RemotePlan(
            self._prediction(answer),
            trajectory,
            decode_array(answer["plan"]["ee_path"]["poses"], "ee_path.poses"),
            list(answer["plan"]["unreachable"]),
            dict(answer["plan"]["report"]),
        )
