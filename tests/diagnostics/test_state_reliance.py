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

LENGTH, SIZE = 30, 28


@pytest.fixture
def store(tmp_path):
    """Episode e: image pixels all e, action at t = 10 e + t, state [10 e + t, t] (the state reveals the
    episode: a copycat can read its trajectory off it)."""
    with DemoWriter(tmp_path / "demos") as w:
        for e in range(4):
            t = torch.arange(LENGTH, dtype=torch.float32)
            w.add_episode(TensorDict({
                keys.image_key("cam"): torch.full((LENGTH, 3, SIZE, SIZE), e, dtype=torch.uint8),
                keys.STATE: torch.stack([10 * e + t, t], -1),
                keys.ACTION: (10 * e + t).unsqueeze(-1).expand(-1, 3).clone(),
                ("next", keys.DONE): t.eq(LENGTH - 1).unsqueeze(-1),
                ("next", keys.SUCCESS): t.eq(LENGTH - 1).unsqueeze(-1),
            }, batch_size=[LENGTH]), task="toy/task", seed=e, success=True, instruction="reach")
    return DemoStore(tmp_path / "demos")


def toy_config(cameras=("cam",)):
    """The tiny rgb_only config for the toy store: one 28x28 camera (or none), 2-D state, 3-D actions."""
    return tiny_config(camera_names=cameras, state_dim=2, action_dim=3, variant="rgb_only",
                       gep={"num_views": max(1, len(cameras))})


class Scripted:
    """A stand-in actor whose chunk comes either from its images or from its state."""

    def __init__(self, reads: str):
        self.reads = reads
        self.config = toy_config()

    def __call__(self, td):
        state, h = td.get(keys.STATE), torch.arange(self.config.horizon, dtype=torch.float32)
        if self.reads == "state":  # continue the path the state is on
            start = state[:, 0]
        else:  # the object's place from the image, the time from the state
            start = 10 * td.get(keys.image_key("cam"))[:, 0, 0, 0].float() + state[:, 1]
        td.set(keys.ACTION_CHUNK, (start[:, None] + h).unsqueeze(-1).expand(-1, -1, 3).clone())
        return td


def test_a_copycat_lands_on_the_state_and_an_image_reader_on_the_images(store):
    copycat = state_reliance(Scripted("state"), store, [0, 1, 2, 3], times=(0, 5, 20))
    reader = state_reliance(Scripted("images"), store, [0, 1, 2, 3], times=(0, 5, 20))
    assert [r.t for r in copycat] == [0, 5, 20] and all(r.pairs == 4 for r in copycat)
    # pairs (0,1), (1,2), (2,3), (3,0): the chunks differ by 10, 10, 10 and 30
    for c, r in zip(copycat, reader):
        assert c.own_error == r.own_error == 0.0
        assert c.spread == r.spread == pytest.approx(15.0)
        assert (c.to_images, c.to_state) == (pytest.approx(15.0), 0.0)
        assert (r.to_images, r.to_state) == (0.0, pytest.approx(15.0))
    table = format_reliance(copycat)
    assert "| own/spread |" in table and table.count("\n") == 4


def test_times_past_an_episode_are_left_out_and_bad_arguments_are_named(store):
    rows = state_reliance(Scripted("state"), store, [0, 1], times=(0, LENGTH - 1, LENGTH, 500))
    assert [r.t for r in rows] == [0, LENGTH - 1]
    with pytest.raises(ValueError, match="at least 2 episodes"):
        state_reliance(Scripted("state"), store, [0])
    with pytest.raises(ValueError, match="non-negative"):
        state_reliance(Scripted("state"), store, [0, 1], times=(-1,))
    state_only = Scripted("state")
    state_only.config = toy_config(cameras=())
    with pytest.raises(ValueError, match="no cameras"):
        state_reliance(state_only, store, [0, 1])


def test_cli_runs_a_real_policy_on_its_store(store, tmp_path, capsys):
    torch.manual_seed(0)
    policy = save_policy(make_policy(toy_config(), variant="rgb_only"),
                         tmp_path / "policy")
    assert main(["policy", "reliance", str(policy), "--demos", str(store.root), "--held-out", "2", "--times", "0", "3"]) == 0
    out = capsys.readouterr().out
    assert "2 held-out demonstrations" in out
    rows = [line for line in out.splitlines() if line.startswith("|  0 |") or line.startswith("|  3 |")]
    assert len(rows) == 2 and all(line.split("|")[2].strip() == "2" for line in rows)
    with pytest.raises(SystemExit, match="--held-out 1 is invalid"):
        main(["policy", "reliance", str(policy), "--demos", str(store.root), "--held-out", "1"])
