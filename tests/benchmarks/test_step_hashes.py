"""``benchmarks/step_hashes.py``: per-step digests of sub-env 0 under fixed actions."""

import pytest


def test_the_same_run_gives_the_same_digests_and_another_seed_others(benchmark_script, capsys):
    script = benchmark_script("step_hashes")
    runs = []
    for seed in (5, 5, 6):
        assert script.main(["--task", "aloha/plate_top", "--seed", str(seed), "--steps", "3"]) == 0
        runs.append(capsys.readouterr().out.splitlines())
    assert [line.split()[0] for line in runs[0]] == ["reset", "step", "step", "step", "all"]
    assert runs[0] == runs[1]  # deterministic: the clock is left out of the digest
    assert runs[2][0] != runs[0][0] and runs[2][-1] != runs[0][-1]  # the seed reaches the env


@pytest.mark.slow
def test_row_zero_of_two_worker_envs_matches_one_env(benchmark_script, capsys):
    script = benchmark_script("step_hashes")
    outputs = []
    for n in ("1", "2"):
        assert script.main(["--task", "aloha/plate_top", "--seed", "5", "--steps", "3", "--num-envs", n]) == 0
        outputs.append(capsys.readouterr().out)
    assert outputs[0] == outputs[1]


def test_bad_arguments_are_refused(benchmark_script):
    with pytest.raises(SystemExit):
        benchmark_script("step_hashes").main(["--steps", "0"])
