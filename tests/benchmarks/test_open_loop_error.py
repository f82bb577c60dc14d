"""``benchmarks/open_loop_error.py``: any policy's open-loop error on one store's held-out frames."""

import pytest


def test_it_reproduces_the_error_training_logged_on_the_same_store(benchmark_script, tmp_path, capsys):
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.training.behavior_cloning import policy_config_for_store, train_policy
    from geoalign_rl.training.config import TrainConfig
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "demos", cameras=(), lengths=(12, 9, 15, 10))
    policy = policy_config_for_store(DemoStore(root), "tiny", "rgb_only")
    train = TrainConfig.from_preset("tiny", steps=3, ckpt_every=3, log_every=1, val_episodes=1, val_every=3)
    policy_dir = train_policy(root, tmp_path / "run", policy_config=policy, train_config=train, show_progress=False)
    logged = float((tmp_path / "run" / "scalars" / "val_action_error.csv").read_text().split()[-1].split(",")[1])
    script = benchmark_script("open_loop_error")
    assert script.main([str(policy_dir), "--demos", str(root), "--episodes", "1"]) == 0
    row = [line for line in capsys.readouterr().out.splitlines() if line.startswith(f"| {policy_dir} |")]
    assert len(row) == 1 and float(row[0].split("|")[2]) == pytest.approx(logged, abs=1e-4)


def test_a_store_of_another_state_layout_is_one_line(benchmark_script, tmp_path, capsys):
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.training.behavior_cloning import policy_config_for_store, train_policy
    from geoalign_rl.training.config import TrainConfig
    from tests.conftest import write_aloha_shaped_store

    root = write_aloha_shaped_store(tmp_path / "demos", cameras=(), lengths=(12, 9))
    policy = policy_config_for_store(DemoStore(root), "tiny", "rgb_only")
    train = TrainConfig.from_preset("tiny", steps=1, ckpt_every=1, log_every=1)
    policy_dir = train_policy(root, tmp_path / "run", policy_config=policy, train_config=train, show_progress=False)
    other = write_aloha_shaped_store(tmp_path / "oracle", cameras=(), lengths=(12, 9), oracle_dims=3)
    with pytest.raises(SystemExit):
        benchmark_script("open_loop_error").main([str(policy_dir), "--demos", str(other), "--episodes", "1"])
    assert "reads a 14-D stored state" in capsys.readouterr().err
