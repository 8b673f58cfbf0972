"""``tracegen serve``: a network inference server for robot controllers, and its wire format.

- :mod:`tracegen.serve.config` -- :class:`ServeConfig` (address, token, batching, limits);
- :mod:`tracegen.serve.wire` -- the message format shared with :mod:`tracegen.client` (msgpack or JSON,
  arrays as dtype + shape + bytes); no server dependency;
- :mod:`tracegen.serve.schema` -- request validation (one line naming the field, an HTTP status);
- :mod:`tracegen.serve.inference` -- batched prediction, identical per request to ``TraceGen.predict``;
- :mod:`tracegen.serve.batching` -- the dynamic batcher (size / latency bound, per-request timeout);
- :mod:`tracegen.serve.planning` -- the ``plan`` endpoint's trace -> joint trajectory step;
- :mod:`tracegen.serve.app` -- the FastAPI application; :mod:`tracegen.serve.server` -- loading, the
  token rule and uvicorn (also in a background thread, for tests and benchmarks).

Only ``wire`` and ``config`` import without the ``serve`` extra (``pip install tracegen[serve]``).
"""
