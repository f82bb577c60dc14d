"""``benchmarks/readout_by_step.py``: the readout's error at given steps of the store's episodes."""

import pytest
import torch


def test_errors_per_step_and_the_table(benchmark_script, tmp_path, capsys):
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.policy.actor import make_policy
    from geoalign_rl.policy.checkpoint import save_policy
    from geoalign_rl.training.behavior_cloning import policy_config_for_store
    from tests.conftest import write_aloha_shaped_store

    script = benchmark_script("readout_by_step")
    root = write_aloha_shaped_store(tmp_path / "oracle", lengths=(12, 9, 15), oracle_dims=13)
    store = DemoStore(root)
    torch.manual_seed(0)
    actor = make_policy(policy_config_for_store(store, "tiny", "rgb_only", object_pose_readout=True)).eval()
    with torch.no_grad():
        actor.stage("pose").readout.mlp[-1].bias += torch.arange(13.0)  # an error that differs by frame
    errors = script.readout_error_by_step(actor, store, [0, 1], [0, 10])
    assert set(errors) == {0, 10} and all(len(v) == 2 for v in errors.values())
    # step 10 is past the 9-step episode's end: its last frame (8) is measured
    last = script.readout_error_by_step(actor, store, [1], [8])[8]
    assert errors[10][1] == pytest.approx(last[0])
    assert errors[0][0] != pytest.approx(errors[10][0])
    save_policy(actor, tmp_path / "policy")
    assert script.main([str(tmp_path / "policy"), "--demos", str(root), "--val-episodes", "1", "--steps", "0", "5"]) == 0
    table = capsys.readouterr().out
    assert "| training | 0 |" in table and "| held out | 5 |" in table and table.rstrip().endswith("| 1 |")
