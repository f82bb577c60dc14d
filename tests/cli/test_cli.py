"""The `geoalign` entry point: every subcommand has --help, and the doctor runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from geoalign_rl.cli import SUBCOMMANDS, build_parser, main

GEOALIGN = Path(sys.executable).with_name("geoalign")


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_every_subcommand_has_help(name, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([name, "--help"])
    assert exit_info.value.code == 0
    assert "usage: geoalign" in capsys.readouterr().out


def test_the_initial_noise_choices_are_the_policy_configs():
    """The CLI spells the modes without importing torch; the policy config owns them."""
    from geoalign_rl.cli.common import INITIAL_NOISE_CHOICES
    from geoalign_rl.policy.config import INITIAL_NOISE

    assert INITIAL_NOISE_CHOICES == INITIAL_NOISE
    for command in (["eval", "--ckpt", "x", "--out", "y"], ["train", "--demos", "x", "--out", "y"]):
        assert build_parser().parse_args([*command, "--initial-noise", "episode"]).initial_noise == "episode"


def test_unknown_flag_is_an_error(capsys):
    with pytest.raises(SystemExit) as exit_info:
        build_parser().parse_args(["doctor", "--no-such-flag"])
    assert exit_info.value.code == 2


def test_threads_flag_sets_torch_threads_and_rejects_zero(capsys):
    import torch

    before = torch.get_num_threads()
    try:
        assert main(["--threads", "2", "tasks", "list"]) == 0
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    with pytest.raises(SystemExit) as exit_info:
        main(["--threads", "0", "tasks", "list"])
    assert exit_info.value.code == 2 and "--threads 0 is invalid" in capsys.readouterr().err


def test_doctor_runs_and_finds_render_paths():
    out = subprocess.run([str(GEOALIGN), "doctor"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "SAPIEN render (ManiSkill)" in out.stdout
    lines = {l.split()[1]: l for l in out.stdout.splitlines() if l.startswith(("ok", "FAIL", "missing"))}
    assert out.stdout.count("MuJoCo GL=") == 2
    assert any(l.startswith("ok") and "MuJoCo GL=" in l for l in out.stdout.splitlines())
    assert lines, out.stdout


def test_doctor_fails_with_a_hint_when_a_required_path_is_broken():
    # An ICD file that does not exist leaves SAPIEN without a render device.
    env = {"VK_ICD_FILENAMES": "/nonexistent/icd.json", "PATH": "/usr/bin:/bin"}
    out = subprocess.run(
        [str(GEOALIGN), "doctor", "--only", "sapien"], capture_output=True, text=True, timeout=120, env=env
    )
    assert out.returncode == 1, out.stdout + out.stderr
    assert "FAIL" in out.stdout and "fix:" in out.stdout


def test_camera_zoom_flag_parses_camera_factor_pairs_and_names_a_bad_one():
    from geoalign_rl.cli.demos import parse_camera_zoom
    from geoalign_rl.config import ConfigError

    assert parse_camera_zoom(["cam_high=2", "cam_right_wrist=1.25"]) == {"cam_high": 2.0, "cam_right_wrist": 1.25}
    for bad in ("cam_high", "cam_high=x", "=2", "cam_high=-1", "cam_high=inf"):
        with pytest.raises(ConfigError, match=f"--camera-zoom '{bad}' is invalid: expected CAMERA=FACTOR"):
            parse_camera_zoom([bad])
    with pytest.raises(ConfigError, match="--camera-zoom 'cam_high=3' is invalid: .* once per camera"):
        parse_camera_zoom(["cam_high=2", "cam_high=3"])


def test_head_flags_reach_the_head_config_and_a_bad_value_is_named(tmp_path, monkeypatch, capsys):
    from geoalign_rl.policy.config import GeoAlignConfig

    seen = {}

    def fake_config_for_store(store, preset, variant, object_pose_readout=False, **overrides):
        seen["overrides"] = overrides
        return GeoAlignConfig.from_preset(preset, variant=variant, **overrides)

    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.policy_config_for_store", fake_config_for_store)
    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.train_policy",
                        lambda demos, out, *, policy_config, **kw: seen.setdefault("config", policy_config) and out)
    argv = ["train", "--demos", str(tmp_path / "d"), "--out", str(tmp_path / "run"), "--preset", "tiny",
            "--variant", "rgb_only"]
    assert main([*argv, "--state-dropout", "0.8"]) == 0
    assert seen["config"].head.state_dropout == 0.8
    assert seen["config"].head.depth == GeoAlignConfig.from_preset("tiny").head.depth  # merged, not replaced
    seen.clear()
    assert main(argv) == 0 and "head" not in seen["overrides"]
    assert main([*argv, "--state-dropout", "1.0"]) == 2
    assert "error: FlowHeadConfig.state_dropout=1.0 is invalid: expected a probability in [0, 1)" in capsys.readouterr().err
    seen.clear()
    tiny_head = GeoAlignConfig.from_preset("tiny").head
    assert main([*argv, "--head-width", str(2 * tiny_head.width), "--head-depth", "3"]) == 0
    head = seen["config"].head
    assert (head.width, head.depth, head.num_heads) == (2 * tiny_head.width, 3, tiny_head.num_heads)
    assert main([*argv, "--head-width", str(tiny_head.num_heads + 1)]) == 2
    assert f"error: FlowHeadConfig.width={tiny_head.num_heads + 1} is invalid: expected a positive multiple of num_heads" \
        in capsys.readouterr().err


def test_readout_flags_reach_the_policy_config_and_need_the_readout(tmp_path, monkeypatch, capsys):
    from geoalign_rl.policy.config import GeoAlignConfig

    seen = {}

    def fake_config_for_store(store, preset, variant, object_pose_readout=False, **overrides):
        if object_pose_readout:
            overrides["object_pose_dim"] = 13
        return GeoAlignConfig.from_preset(preset, variant=variant, **overrides)

    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.policy_config_for_store", fake_config_for_store)
    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.train_policy",
                        lambda demos, out, *, policy_config, **kw: seen.setdefault("config", policy_config) and out)
    argv = ["train", "--demos", str(tmp_path / "d"), "--out", str(tmp_path / "run"), "--preset", "tiny",
            "--variant", "rgb_only", "--pose-teacher", "0.5", "--pose-teacher-noise", "0.2"]
    assert main([*argv, "--object-pose-readout"]) == 0
    assert (seen["config"].pose_teacher_prob, seen["config"].pose_teacher_noise) == (0.5, 0.2)
    assert main(argv) == 2
    assert "pose_teacher_prob=0.5 is invalid: expected 0 for a policy without an object-pose readout" \
        in capsys.readouterr().err
    blind = [*argv, "--object-pose-readout", "--pose-readout", "keypoints", "--no-head-images"]
    seen.clear()
    assert main(blind) == 0
    assert seen["config"].head_reads_images is False and seen["config"].pose_readout == "keypoints"
    assert main(blind[:-3] + ["--no-head-images"]) == 2  # the token readout reads the head's image tokens
    assert "head_reads_images=False is invalid" in capsys.readouterr().err


def test_train_cameras_pick_the_stores_views_and_no_images_trains_a_state_only_policy(
        tmp_path, monkeypatch, capsys, aloha_shaped_store):
    """One store with cameras trains the camera policy, a one-camera policy or a state-only controller."""
    seen = {}
    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.train_policy",
                        lambda demos, out, *, policy_config, **kw: seen.setdefault("config", policy_config) and out)
    argv = ["train", "--demos", str(aloha_shaped_store), "--out", str(tmp_path / "run"), "--preset", "tiny",
            "--variant", "rgb_only"]
    for extra, cameras in (([], ("cam_high", "cam_right_wrist")), (["--cameras", "cam_right_wrist"], ("cam_right_wrist",)),
                           (["--no-images"], ())):
        seen.clear()
        assert main([*argv, *extra]) == 0
        assert seen["config"].camera_names == cameras
    assert main([*argv, "--cameras", "cam_low"]) == 2
    assert "cameras ['cam_low'] are not in the demonstrations" in capsys.readouterr().err
    assert main([*argv, "--cameras", "cam_high", "--no-images"]) == 2
    assert "--cameras cam_high and --no-images contradict each other" in capsys.readouterr().err


def test_demos_rollouts_records_a_readout_policys_episodes(tmp_path):
    """`demos rollouts` records a readout policy's episodes on the oracle env (the joint state, then the poses)."""
    import json

    import torch

    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.actor import make_policy, tiny_config
    from geoalign_rl.policy.checkpoint import save_policy

    torch.manual_seed(0)
    cfg = tiny_config(variant="rgb_only", camera_names=("cam_high", "cam_right_wrist"), state_dim=14, action_dim=14,
                      processor={"relative_action_dims": ()}, object_pose_dim=13)
    policy = tmp_path / "policy"
    save_policy(make_policy(cfg), policy)
    out = tmp_path / "rollouts"
    argv = ["demos", "rollouts", str(policy), "--task", "aloha/transfer_cube", "--seed", "3000", "--episodes", "2",
            "--max-steps", "2", "--ensemble-decay", "0.01", "--initial-noise", "zeros", "--start-noise", "0.1",
            "--out", str(out)]
    assert main(argv) == 0
    store = DemoStore(out)
    assert [e.seed for e in store.episodes] == [3000, 3001] and store.frames["observation", "state"].shape == (4, 27)
    recorded = store.manifest["collection"]["rollouts"]
    assert recorded["initial_noise"] == "zeros"
    assert recorded["env_options"] == {"max_episode_steps": 2, "start_pose_noise": 0.1}
    with pytest.raises(SystemExit):  # the seed is required: rollouts must not reuse the demonstrations' seeds
        main([a for a in argv if a not in ("--seed", "3000")])


def test_pose_demos_and_init_from_flags_reach_train_policy(tmp_path, monkeypatch):
    from geoalign_rl.policy.config import GeoAlignConfig

    seen = {}
    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.policy_config_for_store",
                        lambda store, preset, variant, object_pose_readout=False, **o:
                        GeoAlignConfig.from_preset(preset, variant=variant, object_pose_dim=13, **o))
    monkeypatch.setattr("geoalign_rl.training.behavior_cloning.train_policy",
                        lambda demos, out, **kw: seen.update(kw) or out)
    assert main(["train", "--demos", str(tmp_path / "d"), "--out", str(tmp_path / "run"), "--preset", "tiny",
                 "--variant", "rgb_only", "--object-pose-readout", "--pose-demos", str(tmp_path / "r"),
                 "--pose-share", "0.25", "--init-from", str(tmp_path / "p")]) == 0
    assert (seen["pose_demos"], seen["pose_share"], seen["init_from"]) == ([tmp_path / "r"], [0.25], tmp_path / "p")
    assert seen["train_config"].pose_mask_symmetric_yaw is False  # the preset's, without the flag
    assert main(["train", "--demos", str(tmp_path / "d"), "--out", str(tmp_path / "run"), "--preset", "tiny",
                 "--variant", "rgb_only", "--object-pose-readout", "--pose-mask-symmetric-yaw"]) == 0
    assert seen["train_config"].pose_mask_symmetric_yaw is True
