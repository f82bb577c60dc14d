"""``benchmarks/readout_closed_loop.py``: a readout policy (or one composed with a controller) in closed loop."""

import json
from pathlib import Path

import pytest
import torch

PLATE_TOP = str(Path(__file__).resolve().parents[2] / "benchmarks" / "ladder_policies" / "plate_top")


@pytest.fixture(scope="module")
def reader(tmp_path_factory):
    """A tiny untrained reader of plate_top's 16 pose entries (the plate, then the block)."""
    from geoalign_rl.policy.actor import make_policy, tiny_config
    from geoalign_rl.policy.checkpoint import save_policy

    torch.manual_seed(0)
    cfg = tiny_config(variant="rgb_only", camera_names=("cam_high", "cam_right_wrist"), state_dim=14, action_dim=14,
                      processor={"relative_action_dims": ()}, object_pose_dim=16, initial_noise="zeros")
    actor = make_policy(cfg).eval()
    actor.stage("pose").readout.fit(torch.randn(50, 16) * 0.1)
    return str(save_policy(actor, tmp_path_factory.mktemp("reader") / "policy"))


def test_one_table_per_task_object_and_both_sources(benchmark_script, reader, tmp_path, capsys):
    script = benchmark_script("readout_closed_loop")
    assert script.main([reader, "--task", "aloha/plate_top", "--episodes", "1", "--seed", "2000",
                        "--max-episode-steps", "3", "--ensemble-decay", "0.01", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "pose source: predicted" in out and "pose source: privileged" in out
    assert "\nplate:\n" in out and "\nblock:\n" in out
    rows = json.loads((tmp_path / "predicted.json").read_text())["readout"]
    assert len(rows) == 3 and all(set(r["by_body"]) == {"plate", "block"} for r in rows)


def test_a_controller_runs_predicted_only_and_privileged_is_refused_first(benchmark_script, reader, capsys):
    script = benchmark_script("readout_closed_loop")
    assert script.main([reader, "--task", "aloha/plate_top", "--episodes", "1", "--seed", "2000",
                        "--max-episode-steps", "2", "--controller", PLATE_TOP]) == 0
    out = capsys.readouterr().out
    assert "pose source: predicted" in out and "privileged" not in out
    with pytest.raises(SystemExit):
        script.main([reader, "--task", "aloha/plate_top", "--controller", PLATE_TOP, "--pose", "privileged"])
    assert "--pose privileged is invalid with --controller" in capsys.readouterr().err


def test_a_controller_reads_the_symmetric_yaw_as_a_composed_checkpoint_would(benchmark_script, reader, monkeypatch):
    """The diagnostic composes as `geoalign policy compose` does: the block's yaw modulo a quarter turn."""
    import geoalign_rl.diagnostics.readout_closed_loop as diag

    built = []

    class Spy(diag.ComposedPolicy):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            built.append(self.symmetric_yaw)

    monkeypatch.setattr(diag, "ComposedPolicy", Spy)
    assert benchmark_script("readout_closed_loop").main(
        [reader, "--task", "aloha/plate_top", "--episodes", "1", "--max-episode-steps", "1", "--controller", PLATE_TOP]) == 0
    (symmetric,) = built
    assert symmetric is not None and symmetric.orders == {"oracle/block/joint": 4}
    assert len(symmetric.layout) == 16 and symmetric.layout[3] == "oracle/block/joint/x"
