"""`geoalign finetune` then `geoalign eval --finetuned` on ALOHA with a tiny policy."""

from __future__ import annotations

import json

import torch

from geoalign_rl.cli import main
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.checkpoint import save_policy


def tiny_base(tmp_path):
    """A tiny one-camera ALOHA base policy, saved under tmp_path/base."""
    torch.manual_seed(0)
    cfg = tiny_config(camera_names=("cam_high",), state_dim=14, action_dim=14, horizon=4, replan_every=2,
                      gep={"num_views": 1}, processor={"relative_action_dims": ()})
    return save_policy(make_policy(cfg, variant="rgb_only"), tmp_path / "base")


def test_finetune_then_eval_finetuned(tmp_path, capsys):
    base = tiny_base(tmp_path)
    run = tmp_path / "run"
    argv = ["finetune", "--ckpt", str(base), "--task", "aloha/transfer_cube", "--out", str(run), "--preset", "tiny",
            "--transitions", "4", "--eval-every", "4", "--eval-episodes", "1", "--max-steps", "6"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "finetune done: 4 of 4 transitions" in out and "| base |" in out and "| t0000004 |" in out
    assert main(argv) == 0  # a rerun resumes a finished run: nothing more to do
    assert "finetune done: 4 of 4 transitions" in capsys.readouterr().out
    assert main(["eval", "--finetuned", str(run), "--task", "aloha/transfer_cube", "--out", str(tmp_path / "ev"),
                 "--episodes", "2", "--max-steps", "6"]) == 0
    records = [json.loads(line) for line in (tmp_path / "ev" / "episodes.jsonl").read_text().splitlines()]
    assert [(r["seed"], r["steps"], r["variant"]) for r in records] == [(0, 6, "rgb_only+dsrl"), (1, 6, "rgb_only+dsrl")]


def test_the_sac_settings_reach_the_run_config(tmp_path):
    """--critics, --gamma, --warmup, --lr, --hidden and --layers override the preset and are saved in run.json."""
    base = tiny_base(tmp_path)
    run = tmp_path / "run"
    assert main(["finetune", "--ckpt", str(base), "--task", "aloha/transfer_cube", "--out", str(run), "--preset", "tiny",
                 "--transitions", "12", "--eval-every", "0", "--max-steps", "6", "--critics", "3", "--gamma", "0.9",
                 "--warmup", "4", "--lr", "0.001", "--hidden", "8", "--layers", "2"]) == 0
    config = json.loads((run / "run.json").read_text())["config"]
    assert (config["num_qvalue_nets"], config["gamma"], config["warmup_transitions"], config["lr"],
            config["hidden"], config["layers"]) == (3, 0.9, 4, 0.001, 8, 2)
    state = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert state["updates"] > 0  # the updates started after the 4 warm-up transitions


def test_a_run_saved_before_a_setting_existed_resumes(tmp_path, capsys):
    """run.json written without step_penalty (older runs): the missing setting counts as its default, 0."""
    base = tiny_base(tmp_path)
    run = tmp_path / "run"
    argv = ["finetune", "--ckpt", str(base), "--task", "aloha/transfer_cube", "--out", str(run), "--preset", "tiny",
            "--transitions", "4", "--eval-every", "0", "--max-steps", "6"]
    assert main(argv) == 0
    meta = json.loads((run / "run.json").read_text())
    del meta["config"]["step_penalty"]
    (run / "run.json").write_text(json.dumps(meta))
    capsys.readouterr()
    assert main([*argv[:-6], "--transitions", "8", "--eval-every", "0", "--max-steps", "6"]) == 0  # resumes
    assert "finetune done: 8 of 8 transitions" in capsys.readouterr().out
    assert main([*argv, "--step-penalty", "0.5"]) == 2  # a setting that differs is still refused
    assert "was started with other settings" in capsys.readouterr().err
