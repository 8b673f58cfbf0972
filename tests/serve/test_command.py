"""``tracegen serve`` as a process: it loads the checkpoint, prints its URL, answers, and stops cleanly on
Ctrl-C (SIGINT) without a traceback (exit status 130, as every interrupted verb)."""

import os
import re
import signal
import subprocess
import sys
import time

from tracegen.client import TraceGenClient

STARTUP_S = 120


def test_the_serve_verb_answers_and_stops_on_ctrl_c(checkpoint, token, make_observation):
    env = {**os.environ, "TRACEGEN_TOKEN": token, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "tracegen", "serve", "--checkpoint", str(checkpoint), "--port", "0"]
    cmd += ["--threads", "1", "--set", "flow.steps=2"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    try:
        url, seen, end = None, [], time.monotonic() + STARTUP_S
        while url is None and time.monotonic() < end:
            line = proc.stderr.readline()
            if not line and proc.poll() is not None:
                break
            seen.append(line)
            match = re.search(r"(http://127\.0\.0\.1:\d+)/v1", line)
            url = match.group(1) if match else None
        assert url, "".join(seen)
        client = TraceGenClient(url, token, retries=5, backoff_s=0.2)
        rgb, depth, K = make_observation()
        assert client.predict(rgb, "pick", depth=depth, K=K).uvz.shape == (100, 33, 3)
        card = client.card()
        assert card["checkpoint"] == checkpoint.name and card["preset"].startswith("tiny")
        assert card["sampling_defaults"]["steps"] == 2  # the --set override reached the model
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    # uvicorn shuts down gracefully, then re-raises the signal: the CLI's "interrupted" status.
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "tracegen serve: interrupted" in err
