"""The server over HTTP on loopback: answers equal in-process ``predict``; health/ready/card; bad payloads,
oversized requests and wrong tokens get the right 4xx with one line naming the field; failures never leak
a traceback; slow requests time out (504); a client leaving mid-request does not hurt the server."""

import http.client
import json
import socket
import time
from urllib.parse import urlparse

import numpy as np
import pytest

from tracegen.client import RequestRejectedError, TraceGenClient
from tracegen.control.predict import sample_disagreement
from tracegen.serve.server import BackgroundServer
from tracegen.serve.wire import JSON, MSGPACK, dumps, encode_array, loads


def raw_call(url, method, path, body=b"", headers=None, token=None):
    """(status, decoded answer, raw bytes) of one HTTP call made by hand."""
    u = urlparse(url)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=60)
    headers = dict(headers or {})
    if token:
        headers["Authorization"] = f"Bearer {token}"
    conn.request(method, path, body=body, headers=headers)
    response = conn.getresponse()
    raw = response.read()
    conn.close()
    media = response.getheader("Content-Type", JSON)
    return response.status, loads(raw, media), raw


def predict_body(obs, **changes):
    rgb, depth, K = obs
    body = {
        "rgb": encode_array(rgb, True),
        "depth": encode_array(depth, True),
        "depth_unit": "m",
        "K": encode_array(K, True),
        "instruction": "pick",
    }
    body.update(changes)
    return {k: v for k, v in body.items() if v is not None}


@pytest.mark.parametrize("use_msgpack", [True, False])
def test_round_trip_equals_in_process_predict_for_the_same_seed(
    server, token, model, make_observation, use_msgpack
):
    rgb, depth, K = make_observation(seed=1)
    client = TraceGenClient(server.url, token, use_msgpack=use_msgpack)
    got = client.predict_samples(rgb, "put it on the plate", depth=depth, K=K, samples=3, seed=7)
    ref = model.predict(rgb, depth, "put it on the plate", K=K, num_samples=3, seed=7)
    assert len(got.traces) == 3
    for a, b in zip(got.traces, ref, strict=True):
        assert np.array_equal(a.uvz, b.uvz) and a.uvz.dtype == np.float32
        assert np.array_equal(a.meta.K, b.meta.K) and a.meta.extra == b.meta.extra
        assert a.meta.image_size == b.meta.image_size and a.has_depth
    assert got.disagreement == sample_disagreement(ref) and got.medoid == got.disagreement["medoid"]
    assert set(got.timing) >= {"decode_s", "queue_s", "inference_s", "batch_size", "total_s"}
    assert got.timing["total_s"] >= got.timing["inference_s"] > 0
    assert np.array_equal(
        client.predict(rgb, "put it on the plate", depth=depth, K=K, samples=3, seed=7).uvz,
        ref[got.medoid].uvz,
    )


def test_2d_prediction_without_depth(client, model, make_observation):
    rgb, _, _ = make_observation(seed=2)
    got = client.predict(rgb, "pick", seed=4)
    ref = model.predict(rgb, None, "pick", seed=4)[0]
    assert not got.has_depth and np.array_equal(got.uvz, ref.uvz)


def test_health_and_ready_are_open_the_card_needs_the_token(server, client, model, checkpoint):
    assert raw_call(server.url, "GET", "/v1/health")[0] == 200
    status, answer, _ = raw_call(server.url, "GET", "/v1/ready")
    assert status == 200 and answer["ready"] is True
    assert raw_call(server.url, "GET", "/v1/card")[0] == 401
    card = client.card()
    from tracegen.model.tracegen import config_digest

    assert card["config_sha256"] == config_digest(model.config)
    assert card["preset"].startswith("tiny (+") and card["checkpoint"] == "in-memory"
    assert card["trace"]["grid_size"] == 10 and card["trace"]["num_steps"] == 33
    assert card["normalization"]["target"] == model.config.flow.target
    assert card["sampling_defaults"]["steps"] == 3 and card["limits"]["max_image_pixels"] == 256 * 256
    assert "/" not in card["encoders"]["text"]  # local folders by name only, no server paths
    assert str(checkpoint.parent) not in json.dumps(card) and card["config"]["text"]["source"] == "bert"


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"rgb": None}, "rgb"),
        ({"instruction": None}, "instruction"),
        ({"rgb": {"dtype": "float32", "shape": [40, 48, 3], "data": b"\0" * 40 * 48 * 12}}, "rgb"),
        ({"rgb": {"dtype": "uint8", "shape": [40, 48], "data": b"\0" * 40 * 48}}, "rgb"),
        ({"depth": encode_array(np.full((40, 48), np.nan, np.float32), True)}, "depth"),
        ({"depth": encode_array(np.zeros((10, 10), np.float32), True)}, "depth"),
        ({"K": encode_array(np.full((3, 3), np.nan), True)}, "K"),
        ({"K": None}, "K"),
        ({"samples": "four"}, "samples"),
    ],
)
def test_bad_payloads_get_422_naming_the_field(server, token, make_observation, changes, field):
    body = dumps(predict_body(make_observation(), **changes), MSGPACK)
    status, answer, raw = raw_call(server.url, "POST", "/v1/predict", body, {"Content-Type": MSGPACK}, token)
    assert status == 422 and answer["field"] == field and answer["error"].startswith(field)
    assert "\n" not in answer["error"] and b"Traceback" not in raw


def test_oversized_requests_get_413(server, token, make_observation):
    big = {"dtype": "uint8", "shape": [1000, 1000, 3], "data": b""}  # beyond max_image_pixels
    body = dumps(predict_body(make_observation(), rgb=big), MSGPACK)
    status, answer, _ = raw_call(server.url, "POST", "/v1/predict", body, {"Content-Type": MSGPACK}, token)
    assert status == 413 and answer["field"] == "rgb"
    huge = b"\0" * 2_100_000  # beyond max_body_bytes, refused before decoding
    status, answer, _ = raw_call(server.url, "POST", "/v1/predict", huge, {"Content-Type": MSGPACK}, token)
    assert status == 413 and answer["field"] == "body"


def test_malformed_bodies_and_media_types(server, token):
    status, answer, _ = raw_call(server.url, "POST", "/v1/predict", b"\xc1", {"Content-Type": MSGPACK}, token)
    assert status == 400 and answer["field"] == "body"
    status, answer, _ = raw_call(
        server.url, "POST", "/v1/predict", b"{}", {"Content-Type": "text/plain"}, token
    )
    assert status == 415
    status, answer, _ = raw_call(server.url, "GET", "/v1/nothing-here")
    assert status == 404 and "\n" not in answer["error"]


def test_json_bodies_work_for_curl_users(server, token, make_observation):
    rgb, _, K = make_observation()
    body = json.dumps(
        {
            "rgb": json.loads(dumps({"a": encode_array(rgb, True)}, JSON))["a"],
            "instruction": "pick",
            "K": K.tolist(),
        }
    ).encode()
    status, answer, _ = raw_call(server.url, "POST", "/v1/predict", body, {"Content-Type": JSON}, token)
    assert status == 200 and len(answer["traces"][0]["uvz"]) == 100  # nested lists in JSON answers


@pytest.mark.parametrize("header", [None, "Bearer wrong-token-0123456789", "Basic abc", "Bearer "])
def test_wrong_or_missing_token_gets_401(server, make_observation, header):
    body = dumps(predict_body(make_observation()), MSGPACK)
    headers = {"Content-Type": MSGPACK, **({"Authorization": header} if header else {})}
    status, answer, _ = raw_call(server.url, "POST", "/v1/predict", body, headers)
    assert status == 401 and answer["error"].startswith("authorization")


def test_client_raises_4xx_with_the_field_and_does_not_retry(client, make_observation, monkeypatch):
    import urllib.request

    calls = []
    real = urllib.request.urlopen
    monkeypatch.setattr(urllib.request, "urlopen", lambda *a, **k: calls.append(1) or real(*a, **k))
    rgb, _, _ = make_observation()
    with pytest.raises(RequestRejectedError) as info:
        client.predict(rgb, "pick", samples=99)
    assert info.value.status == 422 and info.value.field == "samples" and len(calls) == 1


class Proxy:
    """The test model with ``sample`` replaced."""

    def __init__(self, model, sample):
        self._model, self.sample = model, sample

    def __getattr__(self, name):
        return getattr(self._model, name)


def test_server_errors_never_leak_a_traceback(model, make_serve_config, token, make_observation):
    def explode(*args, **kwargs):
        raise RuntimeError("secret detail at /home/someone/model.py")

    with BackgroundServer(Proxy(model, explode), make_serve_config()) as broken:
        body = dumps(predict_body(make_observation()), MSGPACK)
        status, answer, raw = raw_call(
            broken.url, "POST", "/v1/predict", body, {"Content-Type": MSGPACK}, token
        )
    assert status == 500 and "reference" in answer["error"]
    assert b"secret" not in raw and b"Traceback" not in raw and b"model.py" not in raw


def test_slow_requests_time_out_with_504_and_the_server_keeps_going(
    model, make_serve_config, token, make_observation
):
    def slow(*args, **kwargs):
        time.sleep(1.0)
        return model.sample(*args, **kwargs)

    with BackgroundServer(Proxy(model, slow), make_serve_config(request_timeout_s=0.2)) as server:
        body = dumps(predict_body(make_observation()), MSGPACK)
        status, answer, _ = raw_call(
            server.url, "POST", "/v1/predict", body, {"Content-Type": MSGPACK}, token
        )
        assert status == 504 and "timed out" in answer["error"]
        assert raw_call(server.url, "GET", "/v1/health")[0] == 200


def test_the_server_survives_clients_that_leave_mid_request(server, client, token, make_observation, model):
    obs = make_observation(seed=3)
    body = dumps(predict_body(obs), MSGPACK)
    u = urlparse(server.url)
    head = (
        f"POST /v1/predict HTTP/1.1\r\nHost: x\r\nContent-Type: {MSGPACK}\r\n"
        f"Authorization: Bearer {token}\r\nContent-Length: {len(body)}\r\n\r\n"
    ).encode()
    for payload in (head + body[: len(body) // 2], head + body):  # half a body; a whole one, then gone
        with socket.create_connection((u.hostname, u.port), timeout=10) as sock:
            sock.sendall(payload)
            sock.shutdown(socket.SHUT_RDWR)
    time.sleep(0.3)
    rgb, depth, K = obs
    got = client.predict(rgb, "pick", depth=depth, K=K, seed=0)
    assert np.array_equal(got.uvz, model.predict(rgb, depth, "pick", K=K, seed=0)[0].uvz)
    assert client.ready()


def test_a_running_prediction_does_not_block_other_requests(
    model, make_serve_config, token, make_observation
):
    import threading

    started = threading.Event()

    def slow(*args, **kwargs):
        started.set()
        time.sleep(1.5)
        return model.sample(*args, **kwargs)

    with BackgroundServer(Proxy(model, slow), make_serve_config()) as server:
        body = dumps(predict_body(make_observation()), MSGPACK)
        answers = []
        worker = threading.Thread(
            target=lambda: answers.append(
                raw_call(server.url, "POST", "/v1/predict", body, {"Content-Type": MSGPACK}, token)[0]
            )
        )
        worker.start()
        assert started.wait(10)
        t0 = time.monotonic()
        assert raw_call(server.url, "GET", "/v1/card", token=token)[0] == 200  # answered while the model runs
        status = raw_call(server.url, "POST", "/v1/predict", b"\xc1", {"Content-Type": MSGPACK}, token)[0]
        assert status == 400 and time.monotonic() - t0 < 1.0
        worker.join(30)
    assert answers == [200]
