"""One error style for the whole `geoalign` command: an expected failure of any subcommand is one
line `error: <message>` on stderr and exit code 2; `--debug` or GEOALIGN_DEBUG=1 raises it with its
traceback; a count of 0 is refused by the parser; --ckpt takes a policy directory or its
model.safetensors; `geoalign train --ckpt-every N` reaches TrainConfig.ckpt_every."""

from __future__ import annotations

import errno
import json

import pytest

from geoalign_rl.cli import main
from geoalign_rl.config import ConfigError
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.checkpoint import save_policy
from geoalign_rl.run_lock import run_lock


@pytest.fixture(scope="module")
def policy_dir(tmp_path_factory):
    return save_policy(make_policy(tiny_config(), variant="rgb_only"), tmp_path_factory.mktemp("ckpt") / "policy")


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def _corrupt_format(path):
    meta = json.loads((path / "config.json").read_text())
    (path / "config.json").write_text(json.dumps({**meta, "format": "something/else"}))


# (argv builder, what the one line says); every one fails before any heavy work.
FAILURES = {
    "config": (lambda t, p: ["train", "--demos", str(t / "none"), "--out", str(t / "run"), "--preset", "nope"],
               "TrainConfig has no preset 'nope'"),
    "missing file": (lambda t, p: ["policy", "info", "--ckpt", str(t / "nowhere")], "config.json does not exist"),
    "keyerror with a message": (lambda t, p: ["eval", "--random", "--suite", "nope", "--out", str(t / "e")],
                                "no suite 'nope': expected one of"),
    "not a checkpoint": (lambda t, p: ["policy", "info", "--ckpt", str(t / "weights.pt")], "is not a policy checkpoint"),
}


@pytest.mark.parametrize("name", FAILURES)
def test_expected_failures_are_one_line_and_exit_code_2(name, tmp_path, policy_dir, capsys):
    argv, says = FAILURES[name]
    (tmp_path / "weights.pt").write_bytes(b"\0")
    assert main(argv(tmp_path, policy_dir)) == 2
    line = _one_error_line(capsys)
    assert says in line, line


def test_a_checkpoint_mismatch_is_one_line(tmp_path, policy_dir, capsys):
    import shutil

    bad = shutil.copytree(policy_dir, tmp_path / "bad")
    _corrupt_format(bad)
    assert main(["policy", "info", "--ckpt", str(bad)]) == 2
    assert "has format 'something/else'" in _one_error_line(capsys)


def test_a_locked_evaluation_directory_is_one_line(tmp_path, policy_dir, capsys):
    out = tmp_path / "eval"
    with run_lock(out):
        code = main(["eval", "--random", "--task", "aloha/plate_top", "--episodes", "1", "--out", str(out)])
    assert code == 2
    assert "being evaluated by another geoalign eval" in _one_error_line(capsys)


@pytest.mark.parametrize("error, says", [
    (OSError(errno.ENOSPC, "No space left on device"), "No space left on device"),
    (PermissionError(errno.EACCES, "Permission denied"), "Permission denied"),
    (ConfigError("first line:\n  second line"), "first line: second line"),  # multi-line messages are joined
], ids=["enospc", "permission", "multiline"])
def test_os_failures_are_one_line(error, says, monkeypatch, policy_dir, capsys):
    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr("geoalign_rl.policy.checkpoint.read_config", fail)
    assert main(["policy", "info", "--ckpt", str(policy_dir)]) == 2
    assert says in _one_error_line(capsys)


@pytest.mark.parametrize("error", [RuntimeError("a bug"), KeyError("cam_a"), OSError(errno.EIO, "I/O error")],
                         ids=["runtime", "bare-keyerror", "eio"])
def test_a_bug_keeps_its_traceback(error, monkeypatch, policy_dir):
    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr("geoalign_rl.policy.checkpoint.read_config", fail)
    with pytest.raises(type(error)):
        main(["policy", "info", "--ckpt", str(policy_dir)])


def test_debug_flag_and_env_show_the_traceback(tmp_path, monkeypatch, capsys):
    argv = ["policy", "info", "--ckpt", str(tmp_path / "nowhere")]
    with pytest.raises(FileNotFoundError, match="config.json does not exist"):
        main(["--debug", *argv])
    monkeypatch.setenv("GEOALIGN_DEBUG", "1")
    with pytest.raises(FileNotFoundError):
        main(argv)
    monkeypatch.setenv("GEOALIGN_DEBUG", "0")
    assert main(argv) == 2


ZERO_COUNTS = [
    ["eval", "--random", "--task", "t", "--out", "o", "--episodes", "0"],
    ["eval", "--random", "--task", "t", "--out", "o", "--workers", "0"],
    ["train", "--demos", "d", "--out", "o", "--steps", "0"],
    ["train", "--demos", "d", "--out", "o", "--batch-size", "0"],
    ["train", "--demos", "d", "--out", "o", "--grad-accum", "0"],
    ["train", "--demos", "d", "--out", "o", "--ckpt-every", "0"],
    ["demos", "collect", "--task", "t", "--out", "o", "--num", "0"],
    ["geometry", "render", "--out", "o", "--episodes", "0"],
    ["geometry", "train", "--data", "d", "--out", "o", "--batch-size", "0"],
    ["geometry", "cache", "--demos", "d", "--out", "o", "--batch-size", "0"],
    ["finetune", "--ckpt", "c", "--task", "t", "--out", "o", "--transitions", "0"],
    ["finetune", "--ckpt", "c", "--task", "t", "--out", "o", "--eval-episodes", "0"],
    ["finetune", "--ckpt", "c", "--task", "t", "--out", "o", "--eval-seed", "-1"],
    ["finetune", "--ckpt", "c", "--task", "t", "--out", "o", "--critics", "0"],
    ["figures", "depth", "--ckpt", "c", "--task", "t", "--out", "o", "--steps", "-1"],
]


@pytest.mark.parametrize("argv", ZERO_COUNTS, ids=lambda a: " ".join(a[:1] + a[-2:]))
def test_the_parser_refuses_zero_counts(argv, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"argument {argv[-2]}: '{argv[-1]}' is invalid: expected a" in last, last


def test_ckpt_takes_the_directory_or_its_weights_file(policy_dir, capsys):
    assert main(["policy", "info", "--json", "--ckpt", str(policy_dir / "model.safetensors")]) == 0
    assert json.loads(capsys.readouterr().out)["variant"] == "rgb_only"


def test_eval_takes_the_weights_file_as_ckpt(tmp_path, capsys):
    cfg = tiny_config(camera_names=("cam_high",), state_dim=14, action_dim=14, variant="rgb_only",
                      gep={"num_views": 1}, processor={"relative_action_dims": ()})
    ckpt = save_policy(make_policy(cfg), tmp_path / "policy")
    out = tmp_path / "eval"
    argv = ["eval", "--task", "aloha/plate_top", "--episodes", "1", "--max-steps", "2", "--out", str(out)]
    assert main([*argv, "--ckpt", str(ckpt / "model.safetensors")]) == 0
    assert main([*argv, "--ckpt", str(ckpt)]) == 0  # the same checkpoint: resumes, nothing refused
    assert len((out / "episodes.jsonl").read_text().splitlines()) == 1


def test_train_ckpt_every_reaches_the_train_config(tmp_path, monkeypatch):
    seen = {}

    def fake_train_policy(demos, out, *, train_config, **kwargs):
        seen["config"] = train_config
        return tmp_path / "policy"

    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.train_policy", fake_train_policy)
    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.policy_config_for_store", lambda *a, **k: None)
    argv = ["train", "--demos", str(tmp_path / "d"), "--out", str(tmp_path / "run"), "--preset", "tiny"]
    assert main([*argv, "--ckpt-every", "7"]) == 0
    assert seen["config"].ckpt_every == 7
    assert main(argv) == 0
    assert seen["config"].ckpt_every == 10  # the tiny preset's
