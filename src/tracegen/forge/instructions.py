"""Task instructions for each chunk (paper §3.1 and appendix A): three styles with word limits.

``VLMClient`` talks to any OpenAI-compatible chat-completions endpoint (OpenAI, vLLM, Ollama,
LM Studio): frames from the start, middle and end of a chunk go in as data-URL images with the
paper's prompt; the reply must be JSON with ``instruction_1..3`` (checked against the schema and the
word limits). Malformed JSON, over-long instructions, HTTP 429/5xx and network errors are retried
with exponential backoff; other HTTP errors fail at once. Valid replies are cached on disk by a hash
of the request. Offline, :func:`offline_instructions` builds the three styles from source labels
and metadata; human-written instructions are always kept first.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tracegen.errors import TracegenError
from tracegen.forge.config import InstructionConfig
from tracegen.io import atomic_write_text

STYLE_KEYS = ("instruction_1", "instruction_2", "instruction_3")

PROMPT = "\n".join(
    [
        "You are an expert image analyzer. You will receive a sequence of frames from a single video",
        "episode that records a simple manipulation task. The frames are ordered chronologically from",
        "initial state to final state.",
        "",
        "GOAL",
        "Infer the most likely task being performed in this episode and return the OUTPUT FORMAT below.",
        "",
        "TASK INSTRUCTIONS",
        "- IMPORTANT: Do NOT generate a descriptive sentence like",
        '  "The agent is trying to grab the sink faucet."',
        "- Instead, generate instructions as if a human is directly commanding a robot or agent to make",
        "  this situation happen.",
        "- Provide exactly three instructions, one for each category:",
        '  - instruction_1: Direct, simple imperative command, e.g. "Turn on the faucet."',
        "  - instruction_2: Step-by-step explicit manipulation,",
        '    e.g. "Move your gripper toward the faucet handle."',
        '  - instruction_3: Natural human-like request, e.g. "Can you turn on the sink for me?"',
        "- All instructions must explicitly state what object is manipulated and how.",
        "",
        "Instruction length rules",
        "- instruction_1: <= {w1} words",
        "- instruction_2: <= {w2} words",
        "- instruction_3: <= {w3} words",
        "",
        "The operator can be a human, robot, or tool.",
        "",
        "OUTPUT (JSON ONLY)",
        '{{"instruction_1": "<={w1} words imperative command>",',
        ' "instruction_2": "<={w2} words stepwise/explicit command>",',
        ' "instruction_3": "<={w3} words natural human-like request>"}}',
        "",
        "POLICIES",
        "- Do NOT invent objects that are not visible.",
        "- Prefer specific names if clear (banana), else generic ones (container).",
        "- All strings must be in English.",
        "- Return only valid JSON, no markdown or extra text.",
    ]
)

RESPONSE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {key: {"type": "string"} for key in STYLE_KEYS},
    "required": list(STYLE_KEYS),
    "additionalProperties": False,
}

RETRYABLE_HTTP = frozenset({408, 409, 425, 429, 500, 502, 503, 504})


class InstructionError(TracegenError):
    """The VLM gave no valid instructions (after retries); the message says why."""


class ReplyFormatError(InstructionError):
    """One reply was not valid JSON, broke the schema or a word limit (retryable)."""


def word_count(text: str) -> int:
    return len(text.split())


def extract_json(text: str) -> Any:
    """JSON from a reply: raw, inside a ```json fence, or the first '{' to the last '}'."""
    text = text.strip()
    candidates = [text]
    fence = re.search(r"```(?:json)?\s*(.*?)```", text, flags=re.S)
    if fence:
        candidates.append(fence.group(1))
    if "{" in text and "}" in text:
        candidates.append(text[text.index("{") : text.rindex("}") + 1])
    for candidate in candidates:
        try:
            return json.loads(candidate)
        except ValueError:
            continue
    raise ReplyFormatError(f"reply is not valid JSON: {text[:80]!r}")


def validate_reply(data: Any, word_limits: Sequence[int]) -> list[str]:
    """The three instructions in style order, or :class:`ReplyFormatError` naming the problem."""
    if not isinstance(data, dict):
        raise ReplyFormatError(f"reply JSON must be an object, got {type(data).__name__}")
    missing = [k for k in STYLE_KEYS if k not in data]
    if missing:
        raise ReplyFormatError(f"reply JSON lacks {missing}")
    extra = sorted(set(data) - set(STYLE_KEYS))
    if extra:
        raise ReplyFormatError(f"reply JSON has unexpected keys {extra}")
    out = []
    for key, limit in zip(STYLE_KEYS, word_limits, strict=True):
        value = data[key]
        if not isinstance(value, str) or not value.strip():
            raise ReplyFormatError(f"{key} must be a non-empty string")
        if word_count(value) > limit:
            raise ReplyFormatError(f"{key} has {word_count(value)} words, over the limit of {limit}")
        out.append(" ".join(value.split()))
    return out


def encode_frame(rgb: np.ndarray, side: int) -> str:
    """A frame as a base64 JPEG data URL, downscaled so its longer side is at most ``side``."""
    import cv2

    h, w = rgb.shape[:2]
    scale = min(1.0, side / max(h, w))
    if scale < 1.0:
        rgb = cv2.resize(
            rgb, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA
        )
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise InstructionError("cannot encode frame as JPEG")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def sample_frame_positions(count: int, num_frames: int) -> list[int]:
    """``num_frames`` indices spread over ``count`` items: start, (middle...), end."""
    if count <= 0:
        return []
    if num_frames <= 1:
        return [0]
    return sorted({round(x) for x in np.linspace(0, count - 1, num_frames)})


class VLMClient:
    """An OpenAI-compatible chat-completions client that returns validated instructions.

    ``sleep`` is injectable (tests pass a no-op); ``cache_dir`` None disables the cache.
    """

    def __init__(
        self,
        config: InstructionConfig,
        cache_dir: str | Path | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.config = config
        self.cache_dir = Path(cache_dir) if cache_dir else None
        self.sleep = sleep
        self.calls = 0

    def prompt(self) -> str:
        w1, w2, w3 = self.config.word_limits
        return PROMPT.format(w1=w1, w2=w2, w3=w3)

    def _payload(self, images: list[str], existing: Sequence[str]) -> dict[str, Any]:
        cfg = self.config
        text = self.prompt()
        if existing:
            text += "\n\nThe dataset's own instruction for this episode (keep its meaning): " + " | ".join(
                existing
            )
        content: list[dict[str, Any]] = [{"type": "text", "text": text}]
        content += [{"type": "image_url", "image_url": {"url": url}} for url in images]
        payload: dict[str, Any] = {
            "model": cfg.model,
            "messages": [{"role": "user", "content": content}],
            "temperature": cfg.temperature,
            "max_tokens": cfg.max_tokens,
        }
        if cfg.response_format == "json_schema":
            payload["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": "three_instructions", "schema": RESPONSE_SCHEMA, "strict": True},
            }
        elif cfg.response_format == "json_object":
            payload["response_format"] = {"type": "json_object"}
        return payload

    def _cache_path(self, payload: dict[str, Any]) -> Path | None:
        if self.cache_dir is None:
            return None
        key = hashlib.sha256(json.dumps([self.config.base_url, payload], sort_keys=True).encode()).hexdigest()
        return self.cache_dir / f"{key[:32]}.json"

    def _post(self, payload: dict[str, Any]) -> str:
        cfg = self.config
        url = cfg.base_url.rstrip("/") + "/chat/completions"
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(cfg.api_key_env, "") if cfg.api_key_env else ""
        if key:
            headers["Authorization"] = f"Bearer {key}"
        request = urllib.request.Request(
            url, data=json.dumps(payload).encode(), headers=headers, method="POST"
        )
        self.calls += 1
        with urllib.request.urlopen(request, timeout=cfg.timeout_s) as response:
            body = json.loads(response.read().decode("utf-8"))
        try:
            message = body["choices"][0]["message"]
        except (KeyError, IndexError, TypeError):
            raise ReplyFormatError(f"response has no choices[0].message: {str(body)[:80]}") from None
        if message.get("tool_calls"):
            return str(message["tool_calls"][0]["function"]["arguments"])
        content = message.get("content")
        if isinstance(content, list):
            content = "".join(part.get("text", "") for part in content if isinstance(part, dict))
        if not isinstance(content, str):
            raise ReplyFormatError("response message has no text content")
        return content

    def generate(self, frames: Sequence[np.ndarray], existing: Sequence[str] = ()) -> list[str]:
        """Three validated instructions for a chunk's sampled frames (raises InstructionError)."""
        cfg = self.config
        images = [encode_frame(f, cfg.image_side) for f in frames]
        payload = self._payload(images, existing)
        cache = self._cache_path(payload)
        if cache is not None and cache.is_file():
            try:
                return validate_reply(json.loads(cache.read_text()), cfg.word_limits)
            except (ValueError, ReplyFormatError):
                cache.unlink()
        errors: list[str] = []
        for attempt in range(cfg.max_retries + 1):
            delay = min(cfg.backoff_max_s, cfg.backoff_s * 2**attempt)
            try:
                reply = validate_reply(extract_json(self._post(payload)), cfg.word_limits)
            except urllib.error.HTTPError as err:
                errors.append(f"HTTP {err.code}")
                if err.code not in RETRYABLE_HTTP:
                    raise InstructionError(
                        f"VLM {cfg.base_url}: HTTP {err.code} {err.reason} (not retried)"
                    ) from None
                retry_after = err.headers.get("Retry-After") if err.headers else None
                if retry_after and retry_after.replace(".", "", 1).isdigit():
                    delay = min(cfg.backoff_max_s, float(retry_after))
            except (urllib.error.URLError, TimeoutError, ConnectionError) as err:
                errors.append(f"{type(err).__name__}: {getattr(err, 'reason', err)}")
            except (ReplyFormatError, ValueError) as err:
                errors.append(str(err))
            else:
                if cache is not None:
                    atomic_write_text(cache, json.dumps(dict(zip(STYLE_KEYS, reply, strict=True))))
                return reply
            if attempt < cfg.max_retries:
                self.sleep(delay)
        raise InstructionError(
            f"VLM {cfg.base_url}: no valid reply after {cfg.max_retries + 1} attempts ({'; '.join(errors)})"
        )


def _phrase(text: str) -> str:
    text = re.sub(r"[_\-]+", " ", text).strip()
    text = re.sub(r"\s+", " ", text)
    return text.rstrip(".").lower()


def _truncate(text: str, limit: int) -> str:
    words = text.split()
    return " ".join(words[:limit])


def offline_instructions(
    existing: Sequence[str],
    labels: Sequence[str],
    embodiment: str,
    word_limits: Sequence[int],
    default: str,
) -> list[str]:
    """Instructions without a VLM: the source's own instructions if any, else three styles built
    from the first usable label (event label, task name, file name), else ``default``."""
    kept = [" ".join(t.split()) for t in existing if t and t.strip()]
    if kept:
        return kept
    phrase = next((_phrase(label) for label in labels if label and _phrase(label)), "")
    if not phrase:
        return [default]
    actor = {"human": "hand", "": "gripper or hand"}.get(embodiment, "gripper")
    first = _truncate(phrase, word_limits[0] - 0).capitalize() + "."
    second = _truncate(f"Move your {actor} step by step to {phrase}", word_limits[1]) + "."
    third = _truncate(f"Can you {phrase} for me", word_limits[2] - 0) + "?"
    return [first, second, third]


@dataclass
class InstructionResult:
    instructions: list[str]
    source: str
    error: str | None = None


class InstructionGenerator:
    """Picks VLM or offline instructions per chunk and keeps human-written ones first."""

    def __init__(self, config: InstructionConfig, cache_dir: str | Path | None = None) -> None:
        self.config = config
        self.client = VLMClient(config, cache_dir) if config.backend == "vlm" else None

    def generate(
        self, frames: Sequence[np.ndarray], existing: Sequence[str], labels: Sequence[str], embodiment: str
    ) -> InstructionResult:
        cfg = self.config
        offline = offline_instructions(existing, labels, embodiment, cfg.word_limits, cfg.default_instruction)
        if self.client is None:
            return InstructionResult(offline, "source" if existing else "offline")
        picks = [frames[i] for i in sample_frame_positions(len(frames), cfg.num_frames)]
        try:
            generated = self.client.generate(picks, existing)
        except InstructionError as err:
            if not cfg.fallback_offline:
                raise
            return InstructionResult(offline, "offline_after_vlm_error", str(err))
        kept = [" ".join(t.split()) for t in existing if t and t.strip()]
        merged = kept + [g for g in generated if g.lower() not in {k.lower() for k in kept}]
        return InstructionResult(merged, "vlm")
