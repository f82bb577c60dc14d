"""An evaluation directory never mixes checkpoints or settings: every episode record carries its
provenance (checkpoint digest, replan_every, max_steps, variant, first seed), a rerun with other
ones is refused before anything runs, and one `geoalign eval` at a time writes a log."""

from __future__ import annotations

import hashlib
import json

import pytest
import torch

from geoalign_rl.cli import main
from geoalign_rl.config import ConfigError
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.checkpoint import save_policy
from geoalign_rl.reporting.episode_log import EpisodeLog
from geoalign_rl.run_lock import RunLockedError, run_lock

TASK = "aloha/plate_top"


def _tiny_aloha_policy(seed: int):
    """A state-and-instruction policy (rgb_only: no GEP backbone) speaking ALOHA's cam_high at 28x28."""
    torch.manual_seed(seed)
    cfg = tiny_config(camera_names=("cam_high",), state_dim=14, action_dim=14, variant="rgb_only",
                      gep={"num_views": 1}, processor={"relative_action_dims": ()})
    return make_policy(cfg)


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    """Two tiny policy checkpoints with different weights."""
    root = tmp_path_factory.mktemp("policies")
    return [save_policy(_tiny_aloha_policy(seed), root / f"policy{seed}") for seed in (0, 1)]


def _argv(policy_dir, out, *more):
    return ["eval", "--ckpt", str(policy_dir), "--task", TASK, "--episodes", "2", "--max-steps", "3",
            "--out", str(out), *more]


def _refusal(argv, capsys) -> str:
    """Runs `geoalign` expecting a refused evaluation (one line, exit code 2); returns the message."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    with pytest.raises((ConfigError, RunLockedError)):  # what the line says, raised under --debug
        main(["--debug", *argv])
    return err[0]


def _lines(path):
    return path.read_text().splitlines() if path.exists() else []


def test_every_record_carries_its_provenance_and_a_rerun_resumes(policies, tmp_path):
    out = tmp_path / "eval"
    assert main(_argv(policies[0], out)) == 0
    records = EpisodeLog(out / "episodes.jsonl").records()
    digest = hashlib.sha256((policies[0] / "model.safetensors").read_bytes()).hexdigest()
    assert [r["seed"] for r in records] == [0, 1]
    for r in records:
        assert r["provenance"] == {"checkpoint": digest, "replan_every": 2, "max_steps": 3, "variant": "rgb_only",
                                   "seed": 0, "initial_noise": "gaussian", "ensemble_decay": None}
    # The same settings resume (nothing run twice); more episodes of the same range extend the log.
    assert main(_argv(policies[0], out)) == 0
    assert len(_lines(out / "episodes.jsonl")) == 2
    assert main(_argv(policies[0], out, "--episodes", "3")) == 0
    assert [r["seed"] for r in EpisodeLog(out / "episodes.jsonl").records()] == [0, 1, 2]


@pytest.mark.parametrize("change, field", [
    ([], "checkpoint"),  # another --ckpt
    (["--max-steps", "2"], "max_steps"),
    (["--replan-every", "1"], "replan_every"),
    (["--seed", "5"], "seed"),
    (["--label", "other"], "variant"),
], ids=["ckpt", "max-steps", "replan-every", "seed", "label"])
def test_other_settings_are_refused_naming_what_differs(policies, tmp_path, capsys, change, field):
    out = tmp_path / "eval"
    assert main(_argv(policies[0], out)) == 0
    before = _lines(out / "episodes.jsonl")
    policy = policies[1] if field == "checkpoint" else policies[0]
    message = _refusal(_argv(policy, out, *change), capsys)
    old = json.loads(before[0])["provenance"][field]
    assert f"{field}: {old!r} in the log vs" in message and "use another --out" in message, message
    assert len(message.splitlines()) == 1
    assert _lines(out / "episodes.jsonl") == before  # nothing appended


def test_records_without_provenance_are_not_mixed_with(policies, tmp_path, capsys):
    out = tmp_path / "eval"
    old = {"task": TASK, "seed": 0, "success": False, "steps": 3, "variant": "rgb_only"}  # an older geoalign's
    EpisodeLog(out / "episodes.jsonl").append(old)
    message = _refusal(_argv(policies[0], out), capsys)
    assert "without provenance" in message and "use another --out" in message, message
    assert len(_lines(out / "episodes.jsonl")) == 1


def test_another_shards_log_is_checked_too(policies, tmp_path, capsys):
    out = tmp_path / "eval"
    assert main(_argv(policies[1], out, "--shard", "1/2")) == 0
    message = _refusal(_argv(policies[0], out, "--shard", "0/2"), capsys)
    assert "episodes.shard-1-of-2.jsonl" in message and "checkpoint:" in message, message
    assert not (out / "episodes.shard-0-of-2.jsonl").exists()


def test_a_second_eval_on_the_same_out_is_refused_while_one_runs(policies, tmp_path, capsys):
    out = tmp_path / "eval"
    with run_lock(out):  # as a running `geoalign eval --out OUT` holds it
        message = _refusal(_argv(policies[0], out), capsys)
    assert "being evaluated by another geoalign eval" in message and "use another --out" in message, message
    assert not (out / "episodes.jsonl").exists()
    assert main(_argv(policies[0], out)) == 0  # free again once the first is done
