"""The object-pose readout in closed loop: the oracle env's true poses beside the policy's input."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from geoalign_rl import keys
from geoalign_rl.diagnostics.readout_closed_loop import OracleFedPolicy, ReadoutStep, closed_loop_readout, format_closed_loop
from geoalign_rl.policy.actor import make_policy, tiny_config

P = 5


def _actor():
    torch.manual_seed(0)
    actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=P, initial_noise="zeros"))
    actor.stage("pose").readout.fit(torch.randn(50, P) * 0.1)
    return actor.eval()


def _obs(actor, full_state):
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (3, 28, 28), dtype=torch.uint8,
                                                      generator=torch.Generator().manual_seed(1))
                     for c in actor.config.camera_names}, [])
    td[keys.STATE] = full_state
    td[keys.INSTRUCTION] = "pick"
    td[keys.SEED] = torch.tensor([7])
    return td


def test_the_readout_error_is_measured_against_the_env_pose_and_the_state_given_back():
    actor = _actor()
    S = actor.config.state_dim
    full = torch.randn(S + P)
    fed = OracleFedPolicy(actor, actor)
    with torch.no_grad():
        out = fed(_obs(actor, full.clone()))
    assert torch.equal(out[keys.STATE], full)  # the env's full state, as the env gave it
    fed.close()
    assert not actor.stage("pose")._forward_hooks  # the actor is left as it was
    cond = _obs(actor, full[:S].clone())
    with torch.no_grad():
        for stage in actor.conditioning_stages():
            cond = stage(cond)
    pred = actor.stage("pose").readout.denormalize(cond[keys.OBJECT_POSE_NORMALIZED])[:3]
    (row,) = fed.rows
    assert row.seed == 7 and row.t == 0
    assert row.error_cm == pytest.approx(float(100 * (pred - full[S:S + 3]).norm()), rel=1e-5)


@pytest.mark.parametrize("source, moved", [("predicted", True), ("privileged", False)])
def test_privileged_feeds_the_head_the_true_pose(source, moved):
    """With the true pose the chunk no longer depends on what the readout predicts."""
    actor = _actor()
    full = torch.randn(actor.config.state_dim + P)
    fed = OracleFedPolicy(actor, actor, pose_source=source)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):  # the zeros initial noise
        before = fed(_obs(actor, full.clone()))[keys.ACTION_CHUNK]
        actor.stage("pose").readout.mlp[-1].bias += 3.0
        after = fed(_obs(actor, full.clone()))[keys.ACTION_CHUNK]
    assert (not torch.allclose(before, after)) == moved


def test_bad_inputs_are_refused():
    actor = _actor()
    with pytest.raises(ValueError, match="oracle=True"):
        OracleFedPolicy(actor, actor)(_obs(actor, torch.randn(actor.config.state_dim)))
    with pytest.raises(ValueError, match="pose_source='true'"):
        OracleFedPolicy(actor, actor, pose_source="true")
    plain = make_policy(tiny_config(variant="rgb_only"))
    with pytest.raises(ValueError, match="no pose stage"):
        OracleFedPolicy(plain, plain)


def test_closed_loop_on_an_aloha_env():
    """Two short episodes on the oracle env: one record per seed, one readout error per step (ensembling)."""
    torch.manual_seed(0)
    cfg = tiny_config(variant="rgb_only", camera_names=("cam_high", "cam_right_wrist"), state_dim=14, action_dim=14,
                      processor={"relative_action_dims": ()}, object_pose_dim=13, initial_noise="zeros")
    actor = make_policy(cfg).eval()
    records, rows = closed_loop_readout(actor, "aloha/transfer_cube", episodes=2, seed=5, ensemble_decay=0.01,
                                        max_episode_steps=4)
    assert [r.seed for r in records] == [5, 6]
    assert sorted((r.seed, r.t) for r in rows) == [(s, t) for s in (5, 6) for t in range(4)]
    assert all(r.error_cm > 0 for r in rows)
    assert all(list(r.by_body) == ["red_box"] and r.by_body["red_box"] == pytest.approx(r.error_cm) for r in rows)
    table = format_closed_loop(records, rows)
    assert "| 0 |" in table and "| 1-19 |" in table
    assert format_closed_loop(records, rows, body="red_box") == table
    with pytest.raises(ValueError, match="body='plate' is not among the recorded objects \\['red_box'\\]"):
        format_closed_loop(records, rows, body="plate")


def test_every_object_of_the_layout_is_measured():
    """A plate task's pose holds the plate (x, y, z) and the block (x, y, z, quaternion, yaw harmonics):
    each one's error is its own slice's, not the first object's."""
    from geoalign_rl.envs.aloha import pose_bodies

    layout = [f"oracle/plate/joint/{c}" for c in "xyz"] + [f"oracle/block/joint/{c}" for c in "xyz"] + ["oracle/block/joint/qw"]
    bodies = pose_bodies(layout)
    assert bodies == {"plate": 0, "block": 3}
    actor = make_policy(tiny_config(variant="rgb_only", object_pose_dim=len(layout), initial_noise="zeros")).eval()
    actor.stage("pose").readout.fit(torch.randn(50, len(layout)) * 0.1)
    S = actor.config.state_dim
    full = torch.randn(S + len(layout))
    fed = OracleFedPolicy(actor, actor, bodies=bodies)
    with torch.no_grad():
        fed(_obs(actor, full.clone()))
    fed.close()
    cond = _obs(actor, full[:S].clone())
    with torch.no_grad():
        for stage in actor.conditioning_stages():
            cond = stage(cond)
    pred = actor.stage("pose").readout.denormalize(cond[keys.OBJECT_POSE_NORMALIZED])
    (row,) = fed.rows
    for body, i in bodies.items():
        assert row.by_body[body] == pytest.approx(float(100 * (pred[i:i + 3] - full[S + i:S + i + 3]).norm()), rel=1e-5)
    assert row.error_cm == row.by_body["plate"]
    with pytest.raises(ValueError, match="bodies=\\{'block': 5\\} is invalid"):
        OracleFedPolicy(actor, actor, bodies={"block": 5})


def test_format_groups_by_step_range():
    from geoalign_rl.evaluation import EpisodeRecord

    recs = [EpisodeRecord("t", 0, True, 3, 1.0, 0.1)]
    table = format_closed_loop(recs, [ReadoutStep(0, 0, 1.0), ReadoutStep(0, 200, 4.0)])
    assert table.splitlines()[2] == "| 0 | 1.00 | 1.00 | - | 1 |"
    assert table.splitlines()[3] == "| 120+ | 4.00 | 4.00 | - | 1 |"


def test_a_partial_replan_of_a_batch_is_refused():
    """With a batch of envs the actor must run on all of them: a partial replan names the problem."""
    from geoalign_rl.policy.replanning import ReplanningPolicy

    actor = _actor()
    fed = OracleFedPolicy(ReplanningPolicy(actor, 4), actor)
    td = _obs(actor, torch.randn(actor.config.state_dim + P)).expand(2).clone()
    td["is_init"] = torch.ones(2, 1, dtype=torch.bool)
    with torch.no_grad():
        fed(td.clone())
        td["is_init"] = torch.tensor([[False], [True]])
        with pytest.raises(ValueError, match="a partial replan"):
            fed(td.clone())


def test_a_composed_policy_fed_the_true_pose_is_its_controller_on_the_oracle_state():
    """OracleFedPolicy(privileged) on a composed policy: the controller reads the env's true poses (the
    pose stage's outputs are replaced, not only the reader's head input); predicted: the readout's."""
    from geoalign_rl.policy.composed_policy import ComposedPolicy

    reader = _actor()
    S = reader.config.state_dim
    controller = make_policy(tiny_config(variant="rgb_only", camera_names=(), state_dim=S + P, oracle_state=True,
                                         initial_noise="zeros")).eval()
    composed = ComposedPolicy(reader, controller)
    full = torch.randn(S + P)
    td = _obs(reader, full)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        taught = OracleFedPolicy(composed, composed, "privileged")(td.clone())[keys.ACTION_CHUNK]
        fed = OracleFedPolicy(composed, composed, "predicted")
        predicted = fed(td.clone())[keys.ACTION_CHUNK]
        oracle = controller(td.select(keys.INSTRUCTION, keys.SEED).set(keys.STATE, full))[keys.ACTION_CHUNK]
        seen = _obs(reader, full[:S])
        own = composed(seen)[keys.ACTION_CHUNK]
    torch.testing.assert_close(taught, oracle, atol=1e-5, rtol=1e-4)  # the normalization round trip
    torch.testing.assert_close(predicted, own)
    assert len(fed.rows) == 1 and not torch.allclose(predicted, oracle)
    with pytest.raises(ValueError, match="with a controller"):
        closed_loop_readout(reader, "aloha/transfer_cube", episodes=1, seed=0, pose_source="privileged",
                            controller=controller)
