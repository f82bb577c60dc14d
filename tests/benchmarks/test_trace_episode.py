"""``benchmarks/trace_episode.py``: a text trace of a policy's ALOHA episode (objects, TCPs, grippers, checks)."""

import pytest


def test_a_trace_prints_the_scene_and_the_tasks_checks(benchmark_script, tmp_path, capsys):
    from geoalign_rl.demos.collection import CollectConfig, collect
    from geoalign_rl.training.behavior_cloning import policy_config_for_store, train_policy
    from geoalign_rl.training.config import TrainConfig
    from geoalign_rl.demos import DemoStore

    demos = tmp_path / "demos"
    collect(CollectConfig(task="aloha/plate_top", num=1, cameras=(), depth=False, oracle=True), demos)
    policy = policy_config_for_store(DemoStore(demos), "tiny", "rgb_only")
    train = TrainConfig.from_preset("tiny", steps=1, ckpt_every=1, log_every=1)
    policy_dir = train_policy(demos, tmp_path / "run", policy_config=policy, train_config=train, show_progress=False)
    script = benchmark_script("trace_episode")
    assert script.main([str(policy_dir), "--task", "aloha/plate_top", "--seed", "2000", "--every", "2",
                        "--max-steps", "3"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("seed 2000: ") and "block (" in out[0] and "plate (" in out[0]
    steps = [line for line in out if line.startswith("  t")]
    assert [s[:6] for s in steps] == ["  t  0", "  t  2"]  # every 2nd of the 3 steps
    assert all("left tcp (" in s and "right tcp (" in s and "grasped=" in s for s in steps)


def test_a_task_without_mujoco_bodies_is_one_line(benchmark_script, tmp_path, capsys):
    with pytest.raises(SystemExit):
        benchmark_script("trace_episode").main([str(tmp_path), "--task", "maniskill/PushCube-v1", "--seed", "1"])
    assert "--task maniskill/PushCube-v1 is invalid" in capsys.readouterr().err
