"""``benchmarks/symmetric_yaw_ceiling.py``: a rung-1 controller fed the true state, or its yaws modulo their symmetry."""

import json
import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from geoalign_rl import keys

PLATE_TOP = str(Path(__file__).resolve().parents[2] / "benchmarks" / "ladder_policies" / "plate_top")


def test_the_controller_reads_the_rewritten_yaw_and_the_env_state_is_kept(benchmark_script):
    from geoalign_rl.policy.symmetric_yaw import SymmetricYaw

    script = benchmark_script("symmetric_yaw_ceiling")
    seen = []

    class Controller(torch.nn.Module):
        in_keys, config = [keys.STATE], None

        def forward(self, td):
            seen.append(td.get(keys.STATE).clone())
            td.set(keys.ACTION_CHUNK, torch.zeros(2, 3))
            return td

    yaw = 0.3 + math.pi / 2  # a quarter turn from 0.3: the same picture
    layout = ["b/cos1yaw", "b/sin1yaw", "b/cos4yaw", "b/sin4yaw"]
    fed = script.SymmetricYawFed(Controller(), SymmetricYaw(layout, {"b": 4}), start=1)
    state = torch.tensor([7.0, math.cos(yaw), math.sin(yaw), math.cos(4 * yaw), math.sin(4 * yaw)])
    td = TensorDict({keys.STATE: state.clone()}, [])
    assert fed(td)[keys.ACTION_CHUNK].shape == (2, 3)
    assert torch.equal(td[keys.STATE], state)  # given back as the env served it
    (read,) = seen
    assert read[0] == 7.0  # the joint state passes
    assert read[1:3].tolist() == pytest.approx([math.cos(0.3), math.sin(0.3)], abs=1e-6)  # the canonical yaw


def test_only_the_symmetric_source_rewrites(benchmark_script, monkeypatch, capsys):
    script = benchmark_script("symmetric_yaw_ceiling")
    calls = []
    forward = script.SymmetricYawFed.forward
    monkeypatch.setattr(script.SymmetricYawFed, "forward", lambda self, td: calls.append(1) or forward(self, td))
    common = ["--task", "aloha/plate_top", "--episodes", "1", "--seed", "2000", "--max-episode-steps", "2"]
    assert script.main([PLATE_TOP, *common, "--sources", "true"]) == 0 and not calls
    assert script.main([PLATE_TOP, *common, "--sources", "symmetric"]) == 0 and calls


def test_a_controller_of_another_task_or_its_own_seeds_are_refused(benchmark_script, capsys):
    script = benchmark_script("symmetric_yaw_ceiling")
    bottle = PLATE_TOP.replace("plate_top", "transparent_bottle")
    with pytest.raises(SystemExit):
        script.main([bottle, "--task", "aloha/plate_top", "--episodes", "1"])
    assert "expected a controller of --task aloha/plate_top" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        script.main([PLATE_TOP, "--task", "aloha/plate_top", "--episodes", "5", "--seed", "0"])
    assert "seeds 0-4 of aloha/plate_top include 5 seeds of the policy's demonstrations" in capsys.readouterr().err


def test_both_sources_run_on_the_oracle_env(benchmark_script, tmp_path, capsys):
    script = benchmark_script("symmetric_yaw_ceiling")
    assert script.main([PLATE_TOP, "--task", "aloha/plate_top", "--episodes", "1",
                        "--seed", "2000", "--max-episode-steps", "3", "--ensemble-decay", "0.01",
                        "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "true: 0/1" in out and "symmetric: 0/1" in out and "'oracle/block/joint': 4" in out
    assert [r["seed"] for r in json.loads((tmp_path / "symmetric.json").read_text())["records"]] == [2000]


def test_a_task_the_controller_was_not_trained_on_is_a_one_line_error(benchmark_script, capsys):
    script = benchmark_script("symmetric_yaw_ceiling")
    with pytest.raises(SystemExit):
        script.main([PLATE_TOP, "--task", "aloha/transfer_cube", "--episodes", "1"])
    assert "expected a controller of --task aloha/transfer_cube" in capsys.readouterr().err
