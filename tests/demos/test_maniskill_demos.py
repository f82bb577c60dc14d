"""The issue's test: collect 5 ManiSkill demonstrations with the expert, read them back, sample chunks.

The default run records one camera at 64 x 64 (plus depth) to stay in the time budget; the slow test
records the task's full camera set at the CPU preset's size, through the CLI, and resumes it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from geoalign_rl import keys
from geoalign_rl.cli import main
from geoalign_rl.demos import ActionChunkSampler, DemoStore
from geoalign_rl.demos.collection import CollectConfig, collect
from geoalign_rl.demos.stats import compute_stats
from geoalign_rl.demos.validate import validate_store

GEOALIGN = Path(sys.executable).with_name("geoalign")
TASK = "maniskill/PushCube-v1"


@pytest.fixture(scope="module")
def pushcube_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("pushcube")
    config = CollectConfig(task=TASK, num=5, seed=0, cameras=("base_camera",), image_size=64)
    report = collect(config, root)
    return root, report


def test_collect_five_demos_read_back_and_sample(pushcube_store):
    root, report = pushcube_store
    assert report.episodes == 5 and report.added == 5
    store = DemoStore(root)
    assert store.num_episodes == 5 and store.num_successes == 5
    assert validate_store(root) == []
    seeds = [e.seed for e in store.episodes]
    assert seeds == sorted(set(seeds)) and seeds[0] == 0
    assert len(store.attempts) >= 5 and len(store.attempts) == len({a["seed"] for a in store.attempts})
    ep = store.episode(0)
    T = ep.batch_size[0]
    assert 20 < T < 200
    assert ep[keys.image_key("base_camera")].shape == (T, 3, 64, 64)
    assert ep[keys.image_key("base_camera")].dtype == torch.uint8
    assert ep[keys.image_key("base_camera")].float().std() > 1  # a rendered scene, not a blank frame
    depth = ep[keys.depth_key("base_camera")]
    assert depth.dtype == torch.float32 and 0.05 < depth.median() < 5  # metres
    assert ep[keys.ACTION].shape == (T, 7)  # pd_ee_delta_pose: the task's control mode
    assert bool(ep["next", keys.SUCCESS][-1]) and ep[keys.SEED].eq(0).all()
    assert ep[keys.INSTRUCTION] == "push the cube to the red and white target"
    assert store.episode_info(0).extra["control_mode"] == "pd_ee_delta_pose"
    # the robot moves: states differ along the episode
    assert (ep[keys.STATE][-1] - ep[keys.STATE][0]).abs().max() > 0.01
    batch = ActionChunkSampler(store, horizon=16, batch_size=8, seed=0).sample()
    assert batch[keys.ACTION_CHUNK].shape == (8, 16, 7) and batch[keys.ACTION_IS_PAD].shape == (8, 16)
    last = ActionChunkSampler(store, horizon=16).sample_at(torch.tensor([store.episodes[0].stop - 1]))
    assert last[keys.ACTION_IS_PAD][0].tolist() == [False] + [True] * 15
    stats = compute_stats(store)
    assert stats["action"].mean.shape == (7,) and (stats["action"].std > 0).any()


def test_cli_info_and_validate(pushcube_store, capsys):
    root, _ = pushcube_store
    assert main(["demos", "info", str(root)]) == 0
    out = capsys.readouterr().out
    assert "episodes: 5 (5 successful)" in out and "action [7]" in out and "(+depth)" in out
    assert main(["demos", "validate", str(root)]) == 0
    assert capsys.readouterr().out.strip().endswith("OK")


def test_collect_again_is_a_no_op(pushcube_store):
    root, _ = pushcube_store
    report = collect(CollectConfig(task=TASK, num=5, cameras=("base_camera",), image_size=64), root)
    assert report.added == 0 and report.episodes == 5


@pytest.mark.slow
def test_cli_collect_all_cameras_interrupt_and_resume(tmp_path):
    cmd = [str(GEOALIGN), "demos", "collect", "--task", "maniskill/PickCube-v1", "--num", "3", "--out",
           str(tmp_path), "--seed", "5"]
    # interrupt the first run once one episode is committed
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        import time

        deadline = time.time() + 600
        while time.time() < deadline and proc.poll() is None:
            manifest = tmp_path / "manifest.json"
            if manifest.exists() and '"episode_000000"' in manifest.read_text():
                break
            time.sleep(1)
        proc.kill()
    finally:
        proc.wait(60)
    first = DemoStore(tmp_path).num_episodes
    assert first >= 1
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout + out.stderr
    store = DemoStore(tmp_path)
    assert store.num_episodes == 3 and validate_store(tmp_path) == []
    assert store.cameras == ["base_camera", "hand_camera"]
    assert store.frames[keys.image_key("hand_camera")].shape[1:] == (3, 128, 128)
    assert [e.seed for e in store.episodes] == [5, 6, 7]


@pytest.mark.slow
def test_cli_import_of_a_planner_file(tmp_path, capsys):
    from geoalign_rl.tasks.maniskill.experts import MotionPlanningExpert

    run = MotionPlanningExpert("PickCube-v1", timeout_s=300).run([0, 1], tmp_path / "plans", "plans")
    out = tmp_path / "store"
    args = ["demos", "import", str(run.traj_path), "--out", str(out), "--cameras", "base_camera", "--image-size", "64"]
    assert main(args) == 0
    assert "2 episodes imported, 0 dropped" in capsys.readouterr().out
    store = DemoStore(out)
    assert [e.seed for e in store.episodes] == [0, 1]
    assert store.episode_info(0).extra["source_control_mode"] == "pd_joint_pos"
    assert sorted(p.name for p in (tmp_path / "plans").iterdir()) == ["plans.h5", "plans.json"]  # nothing added
    assert main(args) == 0
    assert "0 episodes imported, 0 dropped, 2 already in the store" in capsys.readouterr().out
