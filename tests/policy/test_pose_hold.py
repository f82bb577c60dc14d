"""``PoseHold``: a composed policy's readout held at its first look until the objects can have moved."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.checkpoint import load_policy, save_policy
from geoalign_rl.policy.composed_policy import ComposedPolicy
from geoalign_rl.policy.pose_hold import PoseHold, PoseHoldConfig

LAYOUT = ["oracle/plate/joint/x", "oracle/plate/joint/y", "oracle/block/joint/x", "oracle/block/joint/cos4yaw",
          "oracle/cup/joint/x"]


def _hold(**config):
    return PoseHold(PoseHoldConfig(**{"static": ("plate",), "until_grasp": ("block",), **config}), LAYOUT, grippers=[0, 1])


def _step(hold, poses, grippers, init):
    return hold(torch.tensor(poses), torch.tensor(grippers), torch.tensor(init))


def test_static_bodies_keep_the_first_look_grasped_ones_until_an_opened_gripper_closes():
    hold = _hold()
    first = [[1.0, 1.0, 2.0, 2.0, 3.0]]
    assert _step(hold, first, [[0.1, 0.1]], [True]).tolist() == first
    # the grippers start closed: no grasp; the cup (not held) is read every step
    assert _step(hold, [[9.0, 9.0, 8.0, 8.0, 7.0]], [[0.1, 0.1]], [False]).tolist() == [[1.0, 1.0, 2.0, 2.0, 7.0]]
    assert _step(hold, [[9.0, 9.0, 8.0, 8.0, 7.0]], [[0.1, 0.95]], [False]).tolist() == [[1.0, 1.0, 2.0, 2.0, 7.0]]
    assert _step(hold, [[9.0, 9.0, 8.0, 8.0, 7.0]], [[0.1, 0.8]], [False]).tolist() == [[1.0, 1.0, 2.0, 2.0, 7.0]]
    # the opened right gripper closes on the block: from now on the block is read, the plate still held
    assert _step(hold, [[9.0, 9.0, 6.0, 6.0, 7.0]], [[0.1, 0.6]], [False]).tolist() == [[1.0, 1.0, 6.0, 6.0, 7.0]]
    assert _step(hold, [[9.0, 9.0, 5.0, 5.0, 7.0]], [[0.1, 0.97]], [False]).tolist() == [[1.0, 1.0, 5.0, 5.0, 7.0]]
    # a new episode: the new first look, held again
    assert _step(hold, [[4.0, 4.0, 4.0, 4.0, 4.0]], [[0.1, 0.1]], [True]).tolist() == [[4.0] * 5]
    assert _step(hold, [[0.0] * 5], [[0.1, 0.6]], [False]).tolist() == [[4.0, 4.0, 4.0, 4.0, 0.0]]


def test_each_env_of_a_batch_keeps_its_own_episode():
    hold = _hold()
    _step(hold, [[1.0] * 5, [2.0] * 5], [[0.1, 0.1]] * 2, [True, True])
    _step(hold, [[0.0] * 5, [0.0] * 5], [[0.95, 0.1], [0.95, 0.1]], [False, False])  # both open the left gripper
    out = _step(hold, [[5.0] * 5, [6.0] * 5], [[0.5, 0.1], [0.5, 0.1]], [False, True])  # env 1 was just reset
    assert out.tolist() == [[1.0, 1.0, 5.0, 5.0, 5.0], [6.0] * 5]
    out = _step(hold, [[7.0] * 5, [8.0] * 5], [[0.5, 0.1], [0.5, 0.1]], [False, False])
    assert out.tolist() == [[1.0, 1.0, 7.0, 7.0, 7.0], [6.0, 6.0, 6.0, 6.0, 8.0]]  # env 1's gripper has not opened


def test_bad_holds_are_one_line():
    with pytest.raises(ConfigError, match=r"\['block'\] are both static and until_grasp"):
        PoseHoldConfig(static=("block",), until_grasp=("block",))
    with pytest.raises(ConfigError, match="expected 0 < close_below < open_above < 1"):
        PoseHoldConfig(until_grasp=("block",), open_above=0.5, close_below=0.7)
    with pytest.raises(ConfigError, match=r"bodies \['bowl'\] are not in the readout's poses: expected some of"):
        PoseHold(PoseHoldConfig(static=("bowl",)), LAYOUT, grippers=[0])
    with pytest.raises(ConfigError, match="needs the grippers' entries"):
        PoseHold(PoseHoldConfig(until_grasp=("block",)), LAYOUT, grippers=[])
    with pytest.raises(ConfigError, match="expected a dict of"):
        PoseHoldConfig.from_dict({"static": ["plate"], "window": 3})


def _composed(tmp_path, hold: bool):
    """The CLI's composition of a tiny plate_top reader (16 pose entries) with an oracle controller."""
    from geoalign_rl.cli import main

    torch.manual_seed(0)
    aloha = {"processor": {"relative_action_dims": ()}, "action_dim": 14}
    reader = make_policy(tiny_config(variant="rgb_only", object_pose_dim=16, camera_names=("cam_high",), state_dim=14,
                                     gep={"num_views": 1}, initial_noise="zeros", **aloha)).eval()
    reader.stage(keys.POSE_STAGE).readout.fit(torch.randn(50, 16))
    controller = make_policy(tiny_config(variant="rgb_only", camera_names=(), state_dim=30, oracle_state=True,
                                         initial_noise="zeros", **aloha)).eval()
    save_policy(reader, tmp_path / "r", demo_seeds={"aloha/plate_top": {0}})
    save_policy(controller, tmp_path / "c")
    argv = ["policy", "compose", "--reader", str(tmp_path / "r"), "--controller", str(tmp_path / "c"),
            "--out", str(tmp_path / ("held" if hold else "plain"))]
    assert main(argv + (["--hold-static", "plate", "--hold-until-grasp", "block"] if hold else [])) == 0
    return tmp_path / ("held" if hold else "plain")


def test_compose_records_the_hold_and_the_controller_reads_the_first_look(tmp_path, capsys):
    from geoalign_rl.cli import main

    held = load_policy(_composed(tmp_path, hold=True))
    assert "first looks held ['plate'], held until a grasp ['block']" in capsys.readouterr().out
    spec = json.loads((tmp_path / "held" / "config.json").read_text())["pose_hold"]
    assert spec["grippers"] == [6, 13] and spec["layout"][0] == "oracle/plate/joint/x"  # left_gripper, right_gripper
    assert "is_init" in held.in_keys
    g = torch.Generator().manual_seed(1)

    def obs(init: bool, right_gripper: float) -> TensorDict:
        state = torch.zeros(14)
        state[13] = right_gripper
        return TensorDict({keys.image_key("cam_high"): torch.randint(0, 256, (3, 28, 28), dtype=torch.uint8, generator=g),
                           keys.STATE: state, keys.INSTRUCTION: "put the block on the plate",
                           "is_init": torch.tensor([init])}, [])

    def chunk(policy, td):
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return policy(td.clone())[keys.ACTION_CHUNK]

    first, later, grasped = obs(True, 0.1), obs(False, 0.95), obs(False, 0.5)
    with torch.no_grad():
        look = held.poses(first.clone())
    chunk(held, first)
    fed = later.select(keys.INSTRUCTION).set(keys.STATE, torch.cat([later[keys.STATE], look]))
    torch.testing.assert_close(chunk(held, later), chunk(held.controller, fed))  # another image, the first look read
    with torch.no_grad():
        now = held.poses(grasped.clone())
    expect = torch.cat([look[:3], now[3:]])  # the plate held, the block (entries 3..) read once grasped
    fed = grasped.select(keys.INSTRUCTION).set(keys.STATE, torch.cat([grasped[keys.STATE], expect]))
    torch.testing.assert_close(chunk(held, grasped), chunk(held.controller, fed))
    with pytest.raises(KeyError, match="reads the reset marker 'is_init'"):
        held(first.exclude("is_init"))
    plain = _composed(tmp_path, hold=False)  # the same pair without a hold: another composition
    assert "pose_hold" not in json.loads((plain / "config.json").read_text())
    with pytest.raises(SystemExit, match="holds another composition"):
        main(["policy", "compose", "--reader", str(tmp_path / "r"), "--controller", str(tmp_path / "c"),
              "--out", str(plain), "--hold-static", "plate"])


def test_a_held_composition_runs_in_geoalign_eval(tmp_path):
    """Through the collector, with ensembling: the reset marker reaches the hold every step."""
    from geoalign_rl.cli import main
    from geoalign_rl.reporting.episode_log import EpisodeLog

    held = _composed(tmp_path, hold=True)
    assert main(["eval", "--ckpt", str(held), "--task", "aloha/plate_top", "--episodes", "2", "--seed", "3000",
                 "--max-steps", "3", "--ensemble-decay", "0.01", "--out", str(tmp_path / "eval")]) == 0
    records = list(EpisodeLog(next((tmp_path / "eval").glob("*.jsonl"))).records())
    assert [r["steps"] for r in records] == [3, 3]
