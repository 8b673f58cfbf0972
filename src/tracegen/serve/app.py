"""The HTTP application of ``tracegen serve`` (FastAPI on uvicorn).

Endpoints (``/v1``): ``GET health`` (liveness, no token), ``GET ready`` (model loaded and batching;
503 otherwise, no token), ``GET card`` (what the model is), ``POST predict`` and ``POST plan`` (bodies in
msgpack or JSON, see :mod:`tracegen.serve.wire` and :mod:`tracegen.serve.schema`). Every error is
``{"error": "<one line>", "field": <name or null>, "status": <code>}``; a server-side failure answers
500 with an id to find its traceback in the server log, never the traceback itself.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import logging
import time
import uuid
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import Response
from starlette.exceptions import HTTPException as StarletteHTTPException

import tracegen
from tracegen import config as config_lib
from tracegen.errors import BackendUnavailableError, ConfigError, InputError
from tracegen.serve.batching import DynamicBatcher, QueueFullError
from tracegen.serve.config import ServeConfig
from tracegen.serve.inference import Prediction, predict_batch
from tracegen.serve.planning import Planner
from tracegen.serve.schema import PLAN_FIELDS, PREDICT_FIELDS, parse_plan, parse_predict
from tracegen.serve.wire import JSON, MSGPACK, WireError, dumps, loads, trace_to_wire

log = logging.getLogger("tracegen.serve")
API = "/v1"


class HTTPError(Exception):
    """An error answer: HTTP ``status``, one-line ``message``, optionally the ``field`` it is about."""

    def __init__(self, status: int, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.status, self.message, self.field = status, message, field


class ClientGoneError(Exception):
    """The client disconnected before its answer was ready."""


def _source_name(source: str) -> str:
    """A hub id as it is; a local folder by its last component only (no server paths in answers)."""
    return source.rstrip("/").rsplit("/", 1)[-1] if source.startswith(("/", ".", "~")) else source


def _scrub_paths(value: Any) -> Any:
    """``value`` with every local path (a string starting with /, . or ~) cut to its last component."""
    if isinstance(value, dict):
        return {k: _scrub_paths(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_scrub_paths(v) for v in value]
    return _source_name(value) if isinstance(value, str) else value


def _encoder(enc: Any) -> str | None:
    if enc is None:
        return None
    return "conv (trained)" if enc.backend == "conv" else _source_name(enc.source)


def model_card(model: Any, checkpoint: str | Path | None, config: ServeConfig) -> dict[str, Any]:
    """What the served model is: version, preset, config digest, trace spec, normalisation, defaults, limits.

    checkpoint: the folder (or Hub id) it was loaded from; its training record names the preset and the
    validation metrics when present (``tracegen.model.card``), else the preset is the nearest one.
    """
    from tracegen.model.card import CardInfo, card_metadata
    from tracegen.model.tracegen import config_digest

    cfg = model.config
    local = checkpoint is not None and Path(checkpoint).is_dir()
    trained = card_metadata(cfg, CardInfo(), checkpoint if local else None)["tracegen"]
    spec, flow = cfg.trace, cfg.flow
    counts = model.parameter_counts()
    return {
        "tracegen_version": tracegen.__version__,
        "checkpoint": (Path(checkpoint).name if local else str(checkpoint)) if checkpoint else "in-memory",
        "preset": trained["preset"],
        "metrics": trained["metrics"],
        "config_sha256": config_digest(cfg),
        "device": str(model.device),
        "encoders": {
            "rgb_primary": _encoder(cfg.rgb_primary),
            "rgb_secondary": _encoder(cfg.rgb_secondary),
            "depth": _encoder(cfg.depth),
            "text": _source_name(cfg.text.source),
        },
        "trace": {
            "grid_size": spec.grid_size,
            "horizon": spec.horizon,
            "num_points": spec.num_points,
            "num_steps": spec.num_steps,
            "uvz": "u/W, v/H (image fractions), z metres along the query camera's optical axis",
        },
        "normalization": {
            "target": flow.target,
            "method": flow.normalization,
            "scale": list(spec.increment_scale),
            "clip": spec.increment_clip,
        },
        "sampling_defaults": {"steps": flow.steps, "sampler": flow.solver, "guidance": flow.guidance_scale},
        "parameters": {
            "total": int(sum(t for t, _ in counts.values())),
            "trainable": int(sum(tr for _, tr in counts.values())),
        },
        "batching": config_lib.to_dict(config.batching),
        "limits": config_lib.to_dict(config.limits),
        "fields": {"predict": PREDICT_FIELDS, "plan": PLAN_FIELDS},
        "config": _scrub_paths(config_lib.to_dict(cfg)),
    }


def _media(request: Request) -> str:
    """msgpack answers to msgpack requests (or ``Accept: application/msgpack``), else JSON."""
    accept = request.headers.get("accept", "")
    ctype = request.headers.get("content-type", "")
    return MSGPACK if MSGPACK in accept or ctype.startswith(MSGPACK) else JSON


def _answer(request: Request, obj: dict[str, Any], status: int = 200) -> Response:
    media = _media(request)
    return Response(dumps(obj, media), status_code=status, media_type=media)


def _error(request: Request, status: int, message: str, field: str | None = None) -> Response:
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
    media = _media(request)
    body = dumps(
        {"error": message.splitlines()[0] if message else "error", "field": field, "status": status}, media
    )
    return Response(body, status_code=status, media_type=media, headers=headers)


async def _read_body(request: Request, limit: int) -> bytes:
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise WireError("body", f"{declared} bytes exceed the limit of {limit}", 413)
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise WireError("body", f"more than the limit of {limit} bytes", 413)
        chunks.append(chunk)
    return b"".join(chunks)


async def _wait_disconnect(request: Request) -> None:
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            return


async def _await(request: Request, future: asyncio.Future, deadline: float) -> Any:
    """The future's result, unless the client leaves (ClientGoneError) or the deadline passes (504)."""
    gone = asyncio.ensure_future(_wait_disconnect(request))
    try:
        timeout = max(deadline - time.monotonic(), 0.0)
        done, _ = await asyncio.wait({future, gone}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        if future in done:
            return future.result()
        if gone in done:
            raise ClientGoneError
        raise HTTPError(504, "request timed out before the model answered")
    finally:
        gone.cancel()
        if not future.done():
            future.cancel()


def create_app(model: Any, config: ServeConfig, checkpoint: str | Path | None = None) -> FastAPI:
    """The application serving ``model`` (loaded, in eval mode, from ``checkpoint``) under ``config``."""
    limits = config.limits
    state: dict[str, Any] = {"batcher": None, "ready": False}
    planner = Planner()
    card = model_card(model, checkpoint, config)

    def run_batch(requests):
        return predict_batch(model, requests)

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI):
        batcher = DynamicBatcher(
            run_batch, config.batching.max_batch, config.batching.max_wait_s, limits.max_queue
        )
        batcher.start()
        state.update(batcher=batcher, ready=True)
        yield
        state["ready"] = False
        await batcher.stop()

    app = FastAPI(
        title="tracegen serve",
        version=tracegen.__version__,
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        openapi_url=None,
    )
    app.state.tracegen = state

    def authorize(request: Request) -> None:
        if not config.token:
            return
        header = request.headers.get("authorization", "")
        scheme, _, value = header.partition(" ")
        if scheme.lower() != "bearer" or not value:
            raise HTTPError(401, "authorization: missing bearer token (Authorization: Bearer <token>)")
        if not hmac.compare_digest(value.strip().encode(), config.token.encode()):
            raise HTTPError(401, "authorization: wrong token")

    async def guarded(request: Request, handler: Callable[[], Awaitable[dict[str, Any]]]) -> Response:
        try:
            return _answer(request, await handler())
        except HTTPError as err:
            return _error(request, err.status, err.message, err.field)
        except WireError as err:
            return _error(request, err.status, str(err), err.field or None)
        except QueueFullError as err:
            return _error(request, 503, str(err))
        except BackendUnavailableError as err:
            return _error(request, 501, str(err))
        except (InputError, ConfigError) as err:
            return _error(request, 422, str(err))
        except ClientGoneError:
            log.info("client left before its answer (%s %s)", request.method, request.url.path)
            return Response(status_code=499)
        except Exception:
            ref = uuid.uuid4().hex[:12]
            log.exception("internal error %s on %s %s", ref, request.method, request.url.path)
            return _error(request, 500, f"internal server error (reference {ref} in the server log)")

    async def submit(request: Request, req, deadline: float) -> Prediction:
        batcher: DynamicBatcher | None = state["batcher"]
        if batcher is None or not state["ready"]:
            raise HTTPError(503, "server not ready")
        return await _await(request, batcher.submit(req, req.batch_key), deadline)

    def timing(t0: float, t_parsed: float, prediction: Prediction) -> dict[str, Any]:
        total = time.perf_counter() - t0
        return {
            "decode_s": round(t_parsed - t0, 6),
            "queue_s": round(max(prediction.started_at - t_parsed, 0.0), 6),
            "inference_s": round(prediction.inference_s, 6),
            "batch_size": prediction.batch_size,
            "total_s": round(total, 6),
        }

    def traces_answer(prediction: Prediction) -> dict[str, Any]:
        from tracegen.control.predict import sample_disagreement

        disagreement = sample_disagreement(prediction.traces)
        return {
            "traces": [trace_to_wire(t) for t in prediction.traces],
            "medoid": int(disagreement["medoid"]),
            "disagreement": disagreement,
        }

    @app.get(f"{API}/health")
    async def health(request: Request) -> Response:
        return _answer(request, {"status": "ok", "tracegen_version": tracegen.__version__})

    @app.get(f"{API}/ready")
    async def ready(request: Request) -> Response:
        batcher = state["batcher"]
        if not state["ready"] or batcher is None:
            return _error(request, 503, "not ready")
        return _answer(request, {"ready": True, "queued": batcher.queued, "batches_run": batcher.batches_run})

    @app.get(f"{API}/card")
    async def get_card(request: Request) -> Response:
        async def handler():
            authorize(request)
            return card

        return await guarded(request, handler)

    @app.post(f"{API}/predict")
    async def predict(request: Request) -> Response:
        async def handler():
            t0 = time.perf_counter()
            deadline = time.monotonic() + limits.request_timeout_s
            authorize(request)
            raw = await _read_body(request, limits.max_body_bytes)
            body = await asyncio.to_thread(loads, raw, request.headers.get("content-type", ""))
            req = await asyncio.to_thread(parse_predict, body, limits)
            t_parsed = time.perf_counter()
            prediction = await submit(request, req, deadline)
            return {**traces_answer(prediction), "timing": timing(t0, t_parsed, prediction)}

        return await guarded(request, handler)

    @app.post(f"{API}/plan")
    async def plan(request: Request) -> Response:
        async def handler():
            t0 = time.perf_counter()
            deadline = time.monotonic() + limits.request_timeout_s
            authorize(request)
            raw = await _read_body(request, limits.max_body_bytes)
            body = await asyncio.to_thread(loads, raw, request.headers.get("content-type", ""))
            req = await asyncio.to_thread(parse_plan, body, limits)
            t_parsed = time.perf_counter()
            prediction = await submit(request, req.predict, deadline)
            answer = traces_answer(prediction)
            trace = prediction.traces[answer["medoid"]]
            t_plan = time.perf_counter()
            planned = asyncio.ensure_future(asyncio.to_thread(planner.plan, req, trace))
            answer["plan"] = await _await(request, planned, deadline)
            answer["timing"] = {
                **timing(t0, t_parsed, prediction),
                "plan_s": round(time.perf_counter() - t_plan, 6),
            }
            return answer

        return await guarded(request, handler)

    @app.exception_handler(StarletteHTTPException)
    async def http_errors(request: Request, exc: StarletteHTTPException) -> Response:
        return _error(request, exc.status_code, str(exc.detail))

    return app
