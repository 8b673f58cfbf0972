"""TracePolicy with a remote model: ``tracegen sim eval --server URL`` runs a closed loop against a server,
and the remote predictor executes the traces the in-process ModelPredictor would."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("mink")

SIM = ["render.width=64", "render.height=64"]


def test_remote_closed_loop_executes_what_the_in_process_predictor_predicts(client, model):
    from tracegen.control.policy import ModelPredictor, TracePolicy
    from tracegen.control.remote import RemotePredictor
    from tracegen.sim.config import sim_config
    from tracegen.sim.env import SimEnv
    from tracegen.sim.policy import rollout
    from tracegen.sim.tasks import make_task

    policy = TracePolicy(RemotePredictor(client, num_samples=2, seed=5))
    with SimEnv(make_task("block"), 3, sim_config("default", SIM), record=False) as env:
        rollout(env, policy)
        local = ModelPredictor(model, num_samples=2, seed=5)
        local.reset(env)
    assert policy.history  # the loop asked the server at least once
    for entry in policy.history:  # same observations, same seed sequence -> the same traces
        assert np.array_equal(entry["trace"].uvz, local.predict(entry["observation"]).uvz)


def test_sim_eval_cli_runs_against_a_server(server, token, monkeypatch, capsys):
    from tracegen import cli

    for name in ("TRACEGEN_SERVER", "TRACEGEN_CHECKPOINT", "TRACEGEN_REPLAN_EVERY"):
        monkeypatch.setenv(name, "")  # restored afterwards (sim eval sets them for its workers)
    monkeypatch.setenv("TRACEGEN_TOKEN", token)
    argv = ["sim", "eval", "--task", "block", "--episodes", "1", "--server", server.url]
    assert cli.main(argv + [a for s in SIM for a in ("--set", s)]) == 0
    table = capsys.readouterr().out
    assert "block" in table and "tracegen" in table and "/1" in table


def test_sim_eval_refuses_checkpoint_and_server_together(capsys):
    from tracegen import cli

    assert cli.main(["sim", "eval", "--checkpoint", "x", "--server", "http://127.0.0.1:1"]) == 1
    assert "pass one" in capsys.readouterr().err
