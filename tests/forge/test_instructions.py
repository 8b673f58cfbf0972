"""The VLM client against a local chat-completions server; offline fallback from labels."""

from __future__ import annotations

import json
import threading
from dataclasses import replace
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from tracegen.forge.config import InstructionConfig
from tracegen.forge.instructions import (
    InstructionError,
    InstructionGenerator,
    VLMClient,
    extract_json,
    offline_instructions,
    sample_frame_positions,
)

GOOD = {
    "instruction_1": "Slide the card right.",
    "instruction_2": "Move your gripper to the card and push it right.",
    "instruction_3": "Could you push that card to the right?",
}


class ScriptedServer:
    """Answers POST /v1/chat/completions with a scripted list of (status, body) replies."""

    def __init__(self, replies):
        self.replies = list(replies)
        self.requests = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                length = int(self.headers["Content-Length"])
                outer.requests.append((self.path, json.loads(self.rfile.read(length))))
                status, body = outer.replies.pop(0) if outer.replies else (500, "exhausted")
                if status == 200 and not isinstance(body, str):
                    content = body if isinstance(body, str) else json.dumps(body)
                    body = json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}]})
                data = body.encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.02,), daemon=True)

    @property
    def url(self):
        return f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()


def chat(content: str) -> tuple[int, str]:
    return 200, json.dumps({"choices": [{"message": {"content": content}}]})


FRAMES = [np.full((40, 60, 3), v, np.uint8) for v in (10, 120, 240)]


def client(url, tmp_path=None, **changes):
    config = replace(InstructionConfig(backend="vlm", base_url=url, backoff_s=0.0, max_retries=2), **changes)
    return VLMClient(config, cache_dir=tmp_path, sleep=lambda s: None)


def test_valid_reply_is_parsed_and_the_request_follows_the_protocol(tmp_path):
    with ScriptedServer([chat(json.dumps(GOOD))]) as server:
        out = client(server.url, tmp_path).generate(FRAMES, existing=["push the card"])
    assert out == list(GOOD.values())
    path, payload = server.requests[0]
    assert path == "/v1/chat/completions"
    content = payload["messages"][0]["content"]
    assert sum(part["type"] == "image_url" for part in content) == 3
    assert content[1]["image_url"]["url"].startswith("data:image/jpeg;base64,")
    assert "push the card" in content[0]["text"] and "<= 10 words" in content[0]["text"]
    assert payload["response_format"]["type"] == "json_schema"


def test_cache_answers_a_repeated_request_without_http(tmp_path):
    with ScriptedServer([chat(json.dumps(GOOD))]) as server:
        first = client(server.url, tmp_path).generate(FRAMES)
        again = client(server.url, tmp_path)
        assert again.generate(FRAMES) == first
        assert again.calls == 0 and len(server.requests) == 1


@pytest.mark.parametrize(
    "bad",
    [
        chat("Sure! Here you go: instruction one is to slide"),  # not JSON
        chat(
            json.dumps({**GOOD, "instruction_1": "Please now slide the small blue card all the way right"})
        ),  # 11 words
        chat(json.dumps({"instruction_1": "Slide it."})),  # missing keys
        (500, "server error"),
        (429, "slow down"),
    ],
)
def test_bad_replies_are_retried_then_succeed(bad):
    with ScriptedServer([bad, chat("```json\n" + json.dumps(GOOD) + "\n```")]) as server:
        assert client(server.url).generate(FRAMES) == list(GOOD.values())
        assert len(server.requests) == 2


def test_persistent_failure_is_reported_after_all_retries():
    with ScriptedServer([(503, "down")] * 5) as server:
        with pytest.raises(InstructionError, match="after 3 attempts") as err:
            client(server.url).generate(FRAMES)
        assert len(server.requests) == 3
    assert "\n" not in str(err.value)


def test_client_errors_are_not_retried():
    with ScriptedServer([(401, "no key"), chat(json.dumps(GOOD))]) as server:
        with pytest.raises(InstructionError, match="HTTP 401"):
            client(server.url).generate(FRAMES)
        assert len(server.requests) == 1


def test_unreachable_endpoint_falls_back_to_offline_instructions_and_says_so():
    config = InstructionConfig(backend="vlm", base_url="http://127.0.0.1:9/v1", max_retries=0, timeout_s=2)
    made = InstructionGenerator(config).generate(
        FRAMES, existing=[], labels=["pick_up_cup"], embodiment="human"
    )
    assert made.source == "offline_after_vlm_error" and made.error
    assert made.instructions[0] == "Pick up cup."


def test_generator_keeps_human_instructions_first_and_adds_vlm_styles(tmp_path):
    with ScriptedServer([chat(json.dumps(GOOD))]) as server:
        config = InstructionConfig(backend="vlm", base_url=server.url)
        made = InstructionGenerator(config, tmp_path).generate(FRAMES * 3, ["Put the card away."], [], "fr3")
        assert len(server.requests[0][1]["messages"][0]["content"]) == 1 + 3  # start, middle, end frames
    assert made.instructions == ["Put the card away.", *GOOD.values()]


def test_offline_instructions_follow_the_word_limits():
    out = offline_instructions(
        [],
        ["", "open_the_top_drawer_of_the_wooden_cabinet_slowly_and_carefully_now"],
        "fr3",
        (10, 20, 15),
        "default",
    )
    assert len(out) == 3
    assert [len(s.split()) <= n for s, n in zip(out, (10, 20, 15), strict=True)] == [True] * 3
    assert offline_instructions(["  keep   me "], ["x"], "", (10, 20, 15), "d") == ["keep me"]
    assert offline_instructions([], [""], "", (10, 20, 15), "the default") == ["the default"]


def test_json_extraction_and_frame_sampling():
    assert extract_json('noise {"a": 1} trailing') == {"a": 1}
    assert sample_frame_positions(9, 3) == [0, 4, 8]
    assert sample_frame_positions(1, 3) == [0]
