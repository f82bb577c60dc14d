"""Seeds are checked where they enter: a negative seed is refused, never run as the envs' "no seed" -1."""

from __future__ import annotations

import pytest

from geoalign_rl.cli import build_parser, main
from geoalign_rl.config import ConfigError
from geoalign_rl.evaluation import EvaluationConfig, evaluate, evaluate_to_log

# Every subcommand with a --seed flag (all of them take it from add_common).
SEEDED_COMMANDS = [
    ["eval"], ["demos", "collect"], ["train"], ["finetune"], ["ablate"], ["demo"],
    ["geometry", "render"], ["geometry", "import"], ["figures", "depth"], ["figures", "attention"],
]


@pytest.mark.parametrize("command", SEEDED_COMMANDS, ids=" ".join)
@pytest.mark.parametrize("bad", ["-1", "-7", "1.5", "abc"])
def test_cli_refuses_a_bad_seed_with_one_line(command, bad, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([*command, f"--seed={bad}"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.endswith(f"error: argument --seed: {bad!r} is invalid: expected a non-negative integer"), err


def test_cli_still_takes_a_good_seed():
    assert build_parser().parse_args(["eval", "--out", "x", "--seed", "12"]).seed == 12
    assert build_parser().parse_args(["eval", "--out", "x"]).seed == 0


@pytest.mark.parametrize("bad", [-1, -5, 1.5, "3", True])
def test_evaluation_config_refuses_a_bad_seed(bad):
    with pytest.raises(ConfigError, match=rf"^EvaluationConfig\.seed={bad!r} is invalid: expected a non-negative integer$"):
        EvaluationConfig(seed=bad)
    with pytest.raises(ConfigError, match=r"EvaluationConfig\.seed="):
        EvaluationConfig.from_preset("cpu").replace(seed=bad)


def test_evaluate_refuses_a_negative_seed_before_running_anything():
    # env=None: the check must come before the env is touched.
    with pytest.raises(ConfigError, match=r"^evaluate\.seed=-1 is invalid: expected a non-negative integer$"):
        evaluate(None, None, num_episodes=2, seed=-1, task="t")
    with pytest.raises(ConfigError, match=r"^evaluate\.seeds\[1\]=-2 is invalid: expected a non-negative integer$"):
        evaluate(None, None, seeds=[3, -2], task="t")


def test_evaluate_to_log_refuses_a_negative_seed_and_writes_nothing(tmp_path):
    log_path = tmp_path / "episodes.jsonl"
    with pytest.raises(ConfigError, match=r"^evaluate_to_log\.seed=-3 is invalid: expected a non-negative integer$"):
        evaluate_to_log(None, None, log_path, task="t", num_episodes=2, seed=-3)
    assert list(tmp_path.iterdir()) == []


def test_numpy_integer_seeds_are_accepted():
    np = pytest.importorskip("numpy")
    assert EvaluationConfig(seed=np.int64(4)).seed == 4


def test_the_issues_command_line_fails_instead_of_running_unseeded(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--episodes", "1", "--seed", "-1", "--out", "never_written"])
    assert exit_info.value.code == 2
    assert "argument --seed: '-1' is invalid: expected a non-negative integer" in capsys.readouterr().err
