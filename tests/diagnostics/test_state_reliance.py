"""The copycat check: which episode's chunk a prediction from (images of i, state of j) lands on."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from geoalign_rl import keys
from geoalign_rl.cli import main
from geoalign_rl.demos import DemoStore, DemoWriter
from geoalign_rl.diagnostics.state_reliance import format_reliance, state_reliance
from geoalign_rl.policy.actor import make_policy, tiny_config
from geoalign_rl.policy.checkpoint import save_policy

SIZE = 28
# (task, length) of episodes 0-6; of episodes 0-5, pairs are made within a task: (0,1) (1,2) (2,3) (3,0), (4,5) (5,4)
EPISODES = (("toy/a", 30), ("toy/a", 26), ("toy/a", 30), ("toy/a", 22), ("toy/b", 30), ("toy/b", 30), ("toy/b", 30))


@pytest.fixture
def store(tmp_path):
    """Episode e: image pixels all e, action at t = 10 e + t, state [10 e + t, t] (the state reveals the
    episode: a copycat can read its trajectory off it)."""
    with DemoWriter(tmp_path / "demos") as w:
        for e, (task, n) in enumerate(EPISODES):
            t = torch.arange(n, dtype=torch.float32)
            w.add_episode(TensorDict({
                keys.image_key("cam"): torch.full((n, 3, SIZE, SIZE), e, dtype=torch.uint8),
                keys.STATE: torch.stack([10 * e + t, t], -1),
                keys.ACTION: (10 * e + t).unsqueeze(-1).expand(-1, 3).clone(),
                ("next", keys.DONE): t.eq(n - 1).unsqueeze(-1),
                ("next", keys.SUCCESS): t.eq(n - 1).unsqueeze(-1),
            }, batch_size=[n]), task=task, seed=e, success=True, instruction="reach")
    return DemoStore(tmp_path / "demos")


def toy_config(cameras=("cam",)):
    """The tiny rgb_only config for the toy store: one 28x28 camera (or none), 2-D state, 3-D actions."""
    return tiny_config(camera_names=cameras, state_dim=2, action_dim=3, variant="rgb_only",
                       gep={"num_views": max(1, len(cameras))})


class Codec:
    """Like the actor's ActionCodec: relative dims are taken against the state's first entry."""

    def __init__(self, relative: bool):
        self.relative = relative

    def encode_actions(self, chunk, state):
        return chunk - state[:, None, :1] if self.relative else chunk.clone()

    def decode_actions(self, chunk, state):
        return chunk + state[:, None, :1] if self.relative else chunk.clone()


class Scripted:
    """A stand-in actor whose chunk comes from its images, its state, or neither."""

    def __init__(self, reads: str, relative: bool = False, initial_noise: str = "zeros"):
        self.reads, self.processor = reads, Codec(relative)
        self.config = toy_config().replace(initial_noise=initial_noise)
        self.noises = []  # the initial noise of every call

    def __call__(self, td):
        state, h = td.get(keys.STATE), torch.arange(self.config.horizon, dtype=torch.float32)
        self.noises.append(td.get(keys.FLOW_NOISE))
        if self.reads == "nothing":  # the network's output: the same relative chunk h for every input
            td.set(keys.ACTION_CHUNK, self.processor.decode_actions(h.expand(len(state), 3, -1).mT, state))
            return td
        if self.reads == "state":  # continue the path the state is on
            start = state[:, 0]
        else:  # the object's place from the image, the time from the state
            start = 10 * td.get(keys.image_key("cam"))[:, 0, 0, 0].float() + state[:, 1]
        td.set(keys.ACTION_CHUNK, (start[:, None] + h).unsqueeze(-1).expand(-1, -1, 3).clone())  # [T, H, 3]
        return td


def test_a_copycat_lands_on_the_state_and_an_image_reader_on_the_images(store):
    copycat = state_reliance(Scripted("state"), store, range(6), times=(0, 5, 25))
    reader = state_reliance(Scripted("images"), store, range(6), times=(0, 5, 25))
    # t = 0, 5: all 6 pairs (chunks differ by 10, 10, 10, 30 and 10, 10); t = 25: the pairs whose
    # shorter episode is longer than 25 steps, (0,1) (1,2) (4,5) (5,4), each 10 apart
    assert [(r.t, r.pairs) for r in copycat] == [(0, 6), (5, 6), (25, 4)]
    for c, r, spread in zip(copycat, reader, (80 / 6, 80 / 6, 10.0)):
        assert c.own_error == r.own_error == 0.0
        assert c.spread == r.spread == pytest.approx(spread)
        assert (c.to_images, c.to_state) == (pytest.approx(spread), 0.0)
        assert (r.to_images, r.to_state) == (0.0, pytest.approx(spread))
    table = format_reliance(copycat)
    assert "| own/spread |" in table and table.count("\n") == 4


def test_a_relative_policy_is_decoded_against_each_state(store):
    # Relative to the state, the toy's demonstrated chunk is always h: a relative policy that outputs h
    # lands on i's chunk on i's state and on j's chunk on j's state. Decoding its mixed output against j's
    # state only (what the actor returns) would count it as a copycat.
    rows = state_reliance(Scripted("nothing", relative=True), store, range(6), times=(0, 5))
    for r in rows:
        assert r.own_error == r.to_images == r.to_state == 0.0 and r.spread > 0


def test_both_predictions_of_a_pair_start_from_the_same_noise(store):
    zeros, gaussian = Scripted("state"), Scripted("state", initial_noise="gaussian")
    state_reliance(zeros, store, range(6), times=(0, 5))
    state_reliance(gaussian, store, range(6), times=(0, 5))
    assert len(gaussian.noises) == 12  # own and mixed, 6 pairs
    assert all(torch.equal(n, torch.zeros(2, 4, 3)) for n in zeros.noises)
    own, mixed = gaussian.noises[0::2], gaussian.noises[1::2]
    assert all(torch.equal(a, b) for a, b in zip(own, mixed)) and own[0].abs().sum() > 0
    assert not torch.equal(own[0], own[1])  # a fresh draw per pair


def test_bad_arguments_are_named(store):
    with pytest.raises(ValueError, match="at least 2 episodes of each task"):
        state_reliance(Scripted("state"), store, [0, 1, 4])
    with pytest.raises(ValueError, match="non-negative"):
        state_reliance(Scripted("state"), store, [0, 1], times=(-1,))
    with pytest.raises(ValueError, match="no pair of episodes is that long"):
        state_reliance(Scripted("state"), store, [0, 1], times=(26, 500))
    state_only = Scripted("state")
    state_only.config = toy_config(cameras=())
    with pytest.raises(ValueError, match="no cameras"):
        state_reliance(state_only, store, [0, 1])


def test_cli_runs_a_real_policy_on_its_store(store, tmp_path, capsys):
    torch.manual_seed(0)
    policy = save_policy(make_policy(toy_config(), variant="rgb_only"), tmp_path / "policy")
    argv = ["policy", "reliance", str(policy), "--demos", str(store.root)]
    assert main([*argv, "--held-out", "2", "--times", "0", "3"]) == 0
    out = capsys.readouterr().out
    assert "4 held-out demonstrations" in out  # the last 2 of each task
    rows = [line for line in out.splitlines() if line.startswith("|  0 |") or line.startswith("|  3 |")]
    assert len(rows) == 2 and all(line.split("|")[2].strip() == "4" for line in rows)  # (2,3) (3,2) (5,6) (6,5)
    for bad, message in ((["--held-out", "1"], "--held-out 1 is invalid"),
                         (["--held-out", "3"], "--held-out 3 is invalid: task 'toy/b' has only 3"),
                         (["--held-out", "2", "--times", "900"], "no pair of episodes is that long")):
        with pytest.raises(SystemExit, match=message):
            main([*argv, *bad])
    with pytest.raises(SystemExit, match="no policy checkpoint"):
        main(["policy", "reliance", str(tmp_path / "nope"), "--demos", str(store.root), "--held-out", "2"])


def test_a_readout_policy_reports_its_position_error_on_each_image_episode(store):
    """A policy with an object-pose readout reads state[0] and predicts state[1] (the store's oracle
    entry); pose_cm is its error on episode i's frames, the mean over the pairs."""
    from geoalign_rl.demos.sampling import ActionChunkSampler
    from geoalign_rl.training.behavior_cloning import object_position_error_cm, split_object_pose

    torch.manual_seed(0)
    actor = make_policy(tiny_config(camera_names=("cam",), state_dim=1, object_pose_dim=1, action_dim=3,
                                    variant="rgb_only", gep={"num_views": 1},
                                    processor={"relative_action_dims": (), "relative_state_index": None}))
    actor.stage("pose").readout.fit(torch.randn(50, 1))
    rows = state_reliance(actor, store, range(6), times=(0, 5))
    sampler = ActionChunkSampler(store, horizon=actor.config.horizon, obs_keys=[keys.image_key("cam"), keys.STATE])
    starts = torch.tensor([store.episodes[e].start for e in range(6)])
    for r in rows:
        batch = split_object_pose(sampler.sample_at(starts + r.t), actor.config)
        assert r.pose_cm == pytest.approx(object_position_error_cm(actor, batch), rel=1e-5)
    assert "pose_cm |" in format_reliance(rows)
    assert "pose_cm" not in format_reliance(state_reliance(Scripted("state"), store, range(6), times=(0,)))
