"""The composed policy (a pixel policy's readout, then a state-only controller): what it computes, the
pairs it refuses, its checkpoint, and `geoalign policy compose` / `geoalign eval` running it."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file, save_file
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys
from geoalign_rl.config import CheckpointMismatchError, ConfigError
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.checkpoint import (load_policy, read_config, read_demo_seeds, save_composed, save_policy,
                                           weights_digest)
from geoalign_rl.policy.composed_policy import ComposedPolicy

P = 5  # pose entries the readout predicts
ALOHA = {"state_dim": 14, "action_dim": 14, "processor": {"relative_action_dims": ()}}


def _pair(aloha: bool = False):
    """A tiny reader (one camera, object-pose readout) and its oracle controller (horizon 6, replan 3); with
    ``aloha``, for transfer_cube's interface (its oracle serves the cube's 13 entries)."""
    torch.manual_seed(0)
    extra = {"camera_names": ("cam_high",), "gep": {"num_views": 1}, **ALOHA} if aloha else {}
    pose_dim = 13 if aloha else P
    reader = make_policy(tiny_config(variant="rgb_only", object_pose_dim=pose_dim, initial_noise="zeros", **extra)).eval()
    reader.stage(keys.POSE_STAGE).readout.fit(torch.randn(50, pose_dim) * 0.1)
    S = reader.config.state_dim
    control = {k: v for k, v in extra.items() if k not in ("camera_names", "gep", "state_dim")}
    controller = make_policy(tiny_config(variant="rgb_only", camera_names=(), state_dim=S + pose_dim, oracle_state=True,
                                         horizon=6, replan_every=3, initial_noise="zeros", **control)).eval()
    return reader, controller


def _obs(reader) -> TensorDict:
    g = torch.Generator().manual_seed(1)
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (3, 28, 28), dtype=torch.uint8, generator=g)
                     for c in reader.config.camera_names}, [])
    td[keys.STATE] = torch.randn(reader.config.state_dim, generator=g)
    td[keys.INSTRUCTION] = "pick up the block"
    return td


def _chunk(policy, td) -> torch.Tensor:
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(td.clone())[keys.ACTION_CHUNK]


def test_the_chunk_is_the_controllers_for_the_state_and_the_predicted_poses():
    reader, controller = _pair()
    policy = ComposedPolicy(reader, controller)
    td = _obs(reader)
    with torch.no_grad():
        poses = policy.poses(td.clone())  # the readout's, denormalized
        cond = td.clone()
        for stage in reader.conditioning_stages():
            cond = stage(cond)
        torch.testing.assert_close(poses, reader.stage(keys.POSE_STAGE).readout.denormalize(cond[keys.OBJECT_POSE_NORMALIZED]))
    fed = td.select(keys.INSTRUCTION).set(keys.STATE, torch.cat([td[keys.STATE], poses]))
    torch.testing.assert_close(_chunk(policy, td), _chunk(controller, fed))
    moved = td.clone()
    view = keys.image_key(reader.config.camera_names[0])
    moved[view] = 255 - moved[view]
    assert not torch.allclose(_chunk(policy, moved), _chunk(policy, td))  # the images reach the chunk


def test_its_config_is_the_readers_interface_with_the_controllers_chunks():
    reader, controller = _pair()
    policy = ComposedPolicy(reader, controller)
    config = policy.config
    assert config.camera_names == reader.config.camera_names and config.state_dim == reader.config.state_dim
    assert not config.oracle_state and config.env_options() == reader.config.env_options()
    assert (config.horizon, config.replan_every) == (6, 3) != (reader.config.horizon, reader.config.replan_every)
    policy.set_inference(ensemble_decay=0.01, initial_noise="gaussian")
    assert controller.config.ensemble_decay == 0.01 and policy.config.ensemble_decay == 0.01
    assert policy.config.initial_noise == "gaussian" and reader.config.initial_noise == "zeros"
    assert policy.label == "rgb_only_readout+controller"
    assert keys.POSE_STAGE in policy.module and policy.stage(keys.POSE_STAGE) is reader.stage(keys.POSE_STAGE)


def test_pairs_that_do_not_compose_are_refused():
    reader, controller = _pair()
    S = reader.config.state_dim
    with pytest.raises(ValueError, match="needs a reader with an object-pose readout"):
        ComposedPolicy(controller, controller)
    longer = make_policy(tiny_config(variant="rgb_only", camera_names=(), state_dim=S + P + 1, oracle_state=True))
    with pytest.raises(ValueError, match=f"expected an oracle-state policy of {S + P} entries"):
        ComposedPolicy(reader, longer)
    pixels = make_policy(tiny_config(variant="rgb_only", state_dim=S + P))  # not an oracle-state policy
    with pytest.raises(ValueError, match="oracle_state=False"):
        ComposedPolicy(reader, pixels)
    other = make_policy(tiny_config(variant="rgb_only", camera_names=(), state_dim=S + P, oracle_state=True,
                                    action_dim=reader.config.action_dim + 1))
    with pytest.raises(ValueError, match="action_dim"):
        ComposedPolicy(reader, other)


def test_a_composed_checkpoint_loads_whole_and_keeps_both_parts_seeds(tmp_path):
    reader, controller = _pair()
    save_policy(reader, tmp_path / "r", demo_seeds={"aloha/plate_top": {0, 1, 2}})
    save_policy(controller, tmp_path / "c", demo_seeds={"aloha/plate_top": {2, 3, 900}})
    out = save_composed(tmp_path / "r", tmp_path / "c", tmp_path / "composed")
    again = load_policy(out)
    assert isinstance(again, ComposedPolicy)
    td = _obs(reader)
    torch.testing.assert_close(_chunk(again, td), _chunk(ComposedPolicy(reader, controller), td))
    assert read_demo_seeds(out) == {"aloha/plate_top": {0, 1, 2, 3, 900}}
    digest = weights_digest(out)
    assert digest.startswith("composed:") and digest != weights_digest(tmp_path / "r")
    with pytest.raises(ConfigError, match="is a composed policy"):
        read_config(out)  # a single policy's reader: one clear line
    with pytest.raises(ConfigError, match="init_from needs one policy's checkpoint; give its reader/ or controller/"):
        load_policy(out, single="init_from")
    with pytest.raises(ValueError, match="single policies"):
        ComposedPolicy(again, controller)
    assert save_composed(tmp_path / "r", tmp_path / "c", out) == out  # the same composition again: kept
    save_policy(make_policy(controller.config), tmp_path / "c2", demo_seeds={"aloha/plate_top": {5}})
    with pytest.raises(FileExistsError, match="holds another composition"):
        save_composed(tmp_path / "r", tmp_path / "c2", out)  # never over another one
    with pytest.raises(ValueError, match="expected an oracle-state policy"):
        save_composed(tmp_path / "r", tmp_path / "r", tmp_path / "wrong")
    assert not (tmp_path / "wrong").exists()  # a pair that does not compose writes nothing
    save_policy(controller, tmp_path / "left", demo_seeds={"aloha/plate_left": {0}})
    with pytest.raises(ConfigError, match=r"trained on \['aloha/plate_top'\] and the controller on \['aloha/plate_left'\]"):
        save_composed(tmp_path / "r", tmp_path / "left", tmp_path / "wrong")
    save_policy(controller, tmp_path / "unrecorded")  # a part without a seed record: the composition has none
    assert read_demo_seeds(save_composed(tmp_path / "r", tmp_path / "unrecorded", tmp_path / "u")) is None
    weights = out / "controller" / "model.safetensors"  # a part changed after composing is refused
    state = load_file(weights)
    first = next(iter(state))
    state[first] = state[first] + 1
    save_file(state, weights)
    with pytest.raises(CheckpointMismatchError, match="the weights the composed policy"):
        load_policy(out)


def test_geoalign_policy_compose_then_eval_on_an_aloha_env(tmp_path, capsys):
    """The CLI writes the composed policy; `geoalign eval` runs it through the collector like any policy,
    names it in the records and refuses its parts' demonstration seeds."""
    from geoalign_rl.cli import main
    from geoalign_rl.reporting.episode_log import EpisodeLog

    reader, controller = _pair(aloha=True)
    save_policy(reader, tmp_path / "r", demo_seeds={"aloha/transfer_cube": {0, 4000}})  # 4000: a readout rollout
    save_policy(controller, tmp_path / "c", demo_seeds={"aloha/transfer_cube": set(range(10))})
    assert main(["policy", "compose", "--reader", str(tmp_path / "r"), "--controller", str(tmp_path / "c"),
                 "--out", str(tmp_path / "p")]) == 0
    assert "the composed policy" in capsys.readouterr().out
    save_policy(make_policy(controller.config), tmp_path / "c2", demo_seeds={"aloha/transfer_cube": {0}})
    with pytest.raises(SystemExit, match="geoalign policy compose: .*holds another composition"):
        main(["policy", "compose", "--reader", str(tmp_path / "r"), "--controller", str(tmp_path / "c2"),
              "--out", str(tmp_path / "p")])
    refused = main(["eval", "--ckpt", str(tmp_path / "p"), "--task", "aloha/transfer_cube", "--episodes", "2",
                    "--seed", "9", "--max-steps", "4", "--out", str(tmp_path / "refused")])
    assert refused != 0 and "include 1 seed of the policy's demonstrations (9; " in capsys.readouterr().err
    refused = main(["eval", "--ckpt", str(tmp_path / "p"), "--task", "aloha/transfer_cube", "--episodes", "1",
                    "--seed", "4000", "--max-steps", "4", "--out", str(tmp_path / "refused")])
    assert refused != 0 and "(4000; " in capsys.readouterr().err  # the reader's seeds too
    assert main(["eval", "--ckpt", str(tmp_path / "p"), "--task", "aloha/transfer_cube", "--episodes", "2",
                 "--seed", "10", "--max-steps", "4", "--ensemble-decay", "0.01", "--out", str(tmp_path / "eval")]) == 0
    records = list(EpisodeLog(next((tmp_path / "eval").glob("*.jsonl"))).records())
    assert [r["seed"] for r in records] == [10, 11] and all(r["steps"] == 4 for r in records)
    assert {r["variant"] for r in records} == {"rgb_only_readout+controller"}
    assert records[0]["provenance"]["checkpoint"] == weights_digest(tmp_path / "p")
    assert json.loads((tmp_path / "p" / "config.json").read_text())["format"] == "geoalign_rl.policy.composed/1"


def test_compose_reads_the_tasks_symmetric_bodies_and_the_controller_gets_consistent_yaws(tmp_path, capsys):
    """plate_top's block is a cube: `policy compose` records its 4-fold yaw (from the reader's demonstrations'
    task), and the composed policy hands the controller entries rewritten from the 4-fold harmonic."""
    from geoalign_rl.cli import main
    from geoalign_rl.policy.symmetric_yaw import SymmetricYaw

    torch.manual_seed(0)
    P16 = 16  # plate xyz, block xyz + quaternion + cos/sin(k yaw) for k = 1, 2, 4
    reader = make_policy(tiny_config(variant="rgb_only", object_pose_dim=P16, camera_names=("cam_high",),
                                     gep={"num_views": 1}, **ALOHA)).eval()
    reader.stage(keys.POSE_STAGE).readout.fit(torch.randn(50, P16))
    controller = make_policy(tiny_config(variant="rgb_only", camera_names=(), state_dim=14 + P16, oracle_state=True,
                                         **{k: v for k, v in ALOHA.items() if k != "state_dim"})).eval()
    save_policy(reader, tmp_path / "r", demo_seeds={"aloha/plate_top": {0}})
    save_policy(controller, tmp_path / "c")
    argv = ["policy", "compose", "--reader", str(tmp_path / "r"), "--controller", str(tmp_path / "c")]
    assert main([*argv, "--out", str(tmp_path / "p")]) == 0
    assert "{'oracle/block/joint': 4}" in capsys.readouterr().out
    policy = load_policy(tmp_path / "p")
    assert isinstance(policy.symmetric_yaw, SymmetricYaw) and policy.symmetric_yaw.orders == {"oracle/block/joint": 4}
    td = _obs(reader)
    with torch.no_grad():
        raw = ComposedPolicy(reader, controller).poses(td.clone())
        poses = policy.poses(td.clone())
    torch.testing.assert_close(poses, policy.symmetric_yaw(raw))
    torch.testing.assert_close(poses[:6], raw[:6])  # positions unchanged
    assert not torch.allclose(poses[6:13], raw[6:13])  # quaternion and k = 1, 2 rewritten
    fed = td.select(keys.INSTRUCTION).set(keys.STATE, torch.cat([td[keys.STATE], poses]))
    torch.testing.assert_close(_chunk(policy, td), _chunk(controller, fed))  # the controller reads them
    unfed = td.select(keys.INSTRUCTION).set(keys.STATE, torch.cat([td[keys.STATE], raw]))
    assert not torch.allclose(_chunk(policy, td), _chunk(controller, unfed))
    with pytest.raises(SystemExit, match="serves 13 pose entries: expected the reader's object_pose_dim 16"):
        main([*argv, "--out", str(tmp_path / "q"), "--task", "aloha/transfer_cube"])
    save_policy(reader, tmp_path / "r2")  # no demonstration record: the task must be named
    with pytest.raises(SystemExit, match="records the demonstrations of no task: expected one task; name it with --task"):
        main(["policy", "compose", "--reader", str(tmp_path / "r2"), "--controller", str(tmp_path / "c"),
              "--out", str(tmp_path / "q")])
