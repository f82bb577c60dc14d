"""Long commands say how far they are, and count flags are refused by the parser.

`geoalign eval` logs one INFO line per finished episode (task, seed, success, steps, the running
success rate k/n of this shard's episodes, old ones included on a resume) and, with
GEOALIGN_PROGRESS=1, shows a tqdm bar on stderr. Zero or negative counts of eval, demos, ablate and
demo stop in argparse with its one-line usage error (exit code 2)."""

from __future__ import annotations

import logging
import re

import pytest
import torch

from geoalign_rl.cli import main
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.checkpoint import save_policy

TASK = "aloha/plate_top"
LINE = re.compile(r"^aloha/plate_top seed (\d+): (success|failure) in (\d+) steps; success (\d+)/(\d+) so far "
                  r"\(of (\d+) episodes\)$")


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    """A state-and-instruction policy (rgb_only: no GEP backbone) speaking ALOHA's cam_high at 28x28."""
    torch.manual_seed(0)
    cfg = tiny_config(camera_names=("cam_high",), state_dim=14, action_dim=14, variant="rgb_only",
                      gep={"num_views": 1}, processor={"relative_action_dims": ()})
    return save_policy(make_policy(cfg), tmp_path_factory.mktemp("policy") / "policy")


@pytest.fixture
def eval_lines(caplog):
    """The per-episode lines logged under geoalign_rl.evaluation (its root logger does not propagate)."""
    logger = logging.getLogger("geoalign_rl")
    logger.addHandler(caplog.handler)
    caplog.set_level(logging.INFO, logger="geoalign_rl")
    try:
        yield lambda: [r.getMessage() for r in caplog.records
                       if r.name == "geoalign_rl.evaluation" and LINE.match(r.getMessage())]
    finally:
        logger.removeHandler(caplog.handler)


def test_eval_logs_one_line_per_episode_with_the_running_success_rate(policy_dir, tmp_path, eval_lines, capsys,
                                                                      monkeypatch):
    from geoalign_rl.reporting.episode_log import EpisodeLog

    monkeypatch.setenv("GEOALIGN_PROGRESS", "1")
    out = tmp_path / "eval"
    argv = ["eval", "--ckpt", str(policy_dir), "--task", TASK, "--max-steps", "3", "--out", str(out)]
    assert main([*argv, "--episodes", "2"]) == 0
    records = {r["seed"]: r for r in EpisodeLog(out / "episodes.jsonl").records()}
    lines = [LINE.match(m).groups() for m in eval_lines()]
    assert [int(g[0]) for g in lines] == [0, 1]
    wins = 0
    for k, (seed, outcome, steps, won, done, total) in enumerate(lines, start=1):
        record = records[int(seed)]
        wins += bool(record["success"])
        assert outcome == ("success" if record["success"] else "failure")
        assert int(steps) == record["steps"]
        assert (int(won), int(done), int(total)) == (wins, k, 2)
    assert "eval aloha/plate_top" in capsys.readouterr().err  # the tqdm bar, forced on

    # A resume counts the episodes already in the log: seed 2 is episode 3 of 3.
    assert main([*argv, "--episodes", "3"]) == 0
    last = LINE.match(eval_lines()[-1]).groups()
    assert last[0] == "2" and (int(last[4]), int(last[5])) == (3, 3)
    all_records = EpisodeLog(out / "episodes.jsonl").records()
    assert int(last[3]) == sum(bool(r["success"]) for r in all_records)


def test_eval_progress_bar_is_hidden_when_stderr_is_not_a_terminal(policy_dir, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("GEOALIGN_PROGRESS", raising=False)
    argv = ["eval", "--ckpt", str(policy_dir), "--task", TASK, "--episodes", "1", "--max-steps", "2",
            "--out", str(tmp_path / "eval")]
    assert main(argv) == 0
    assert "eval aloha/plate_top" not in capsys.readouterr().err


REFUSED = [
    (["eval", "--random", "--task", "t", "--out", "o"], "--workers", "0"),
    (["eval", "--random", "--task", "t", "--out", "o"], "--replan-every", "0"),
    (["eval", "--random", "--task", "t", "--out", "o"], "--max-steps", "0"),
    (["eval", "--random", "--task", "t", "--out", "o"], "--slurm-timeout-min", "0"),
    (["eval", "--random", "--task", "t", "--out", "o"], "--record", "-1"),
    (["eval", "--random", "--task", "t", "--out", "o"], "--workers", "two"),
    (["demos", "collect", "--task", "t", "--out", "o"], "--max-attempts", "0"),
    (["demos", "collect", "--task", "t", "--out", "o"], "--image-size", "0"),
    (["demos", "import", "f.h5", "--out", "o"], "--image-size", "-3"),
    (["ablate", "--out", "o"], "--steps", "0"),
    (["ablate", "--out", "o"], "--num-demos", "0"),
    (["ablate", "--out", "o"], "--max-steps", "0"),
    (["ablate", "--out", "o"], "--episodes", "0"),
    (["demo"], "--steps", "0"),
    (["demo"], "--gep-epochs", "0"),
    (["demo"], "--control-steps", "0"),
    (["demo"], "--num", "0"),
]


@pytest.mark.parametrize("argv, flag, value", REFUSED, ids=lambda a: a if isinstance(a, str) else " ".join(a[:2]))
def test_the_parser_refuses_bad_counts(argv, flag, value, capsys):
    with pytest.raises(SystemExit) as info:
        main([*argv, flag, value])
    assert info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"argument {flag}: '{value}' is invalid: expected a" in last, last


def test_record_zero_is_still_accepted():
    from geoalign_rl.cli import build_parser

    args = build_parser().parse_args(["eval", "--random", "--task", "t", "--out", "o", "--record", "0"])
    assert args.record == 0
