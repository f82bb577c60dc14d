"""The object-position probe of ``benchmarks/gep_object_probe.py``: it must find a linear signal and not invent one."""

from types import SimpleNamespace

import numpy as np
import pytest


@pytest.fixture(scope="module")
def probe(benchmark_script):
    return benchmark_script("gep_object_probe")


def _data(rng, n=120, d=40):
    tasks = np.array(["a", "b", "c"] * (n // 3))
    X = rng.normal(size=(n, d))
    return X, tasks


def test_linear_signal_is_recovered(probe):
    rng = np.random.default_rng(0)
    X, tasks = _data(rng)
    W = np.zeros((X.shape[1], 2))
    W[:5] = rng.normal(size=(5, 2))  # the position lives in a few of the many feature dims
    Y = X @ W * 0.05 + np.stack([np.full(2, ord(t) * 0.01) for t in tasks])  # per-task offsets
    folds = [probe.grouped_folds(tasks, 5, s) for s in range(3)]
    r = probe.ridge_repeated(X, Y, tasks, folds)
    assert r["r2"] > 0.6, r
    assert r["rmse_cm"] < r["baseline_rmse_cm"]


def test_no_signal_gives_no_r2(probe):
    rng = np.random.default_rng(1)
    X, tasks = _data(rng)
    Y = rng.normal(size=(len(tasks), 2)) * 0.05
    folds = [probe.grouped_folds(tasks, 5, s) for s in range(3)]
    assert probe.ridge_repeated(X, Y, tasks, folds)["r2"] < 0.05


def test_folds_hold_every_task(probe):
    tasks = np.array(["a"] * 10 + ["b"] * 40)
    fold = probe.grouped_folds(tasks, 5)
    for f in range(5):
        assert set(tasks[fold == f]) == {"a", "b"}


def test_object_positions_follow_the_seed(probe):
    eps = [SimpleNamespace(task="aloha/plate_top", seed=s) for s in (3, 3, 4)]
    pos = probe.object_positions(eps)
    assert np.allclose(pos[0], pos[1])
    assert not np.allclose(pos[0], pos[2])
    with pytest.raises(ValueError, match="no probe target"):
        probe.object_positions([SimpleNamespace(task="maniskill/PushCube-v1", seed=0)])


def test_policy_tokens_are_the_actors_semantic_tokens_of_the_rows(probe, tmp_path):
    import torch
    from tensordict import TensorDict

    from geoalign_rl import keys
    from geoalign_rl.demos import DemoStore, DemoWriter
    from geoalign_rl.policy.actor import make_policy, tiny_config
    from geoalign_rl.policy.checkpoint import save_policy

    config = tiny_config(camera_names=("cam",), state_dim=2, action_dim=3, variant="rgb_only", gep={"num_views": 1})
    with DemoWriter(tmp_path / "demos") as w:
        for e in range(3):
            t = torch.arange(5, dtype=torch.float32)
            w.add_episode(TensorDict({
                keys.image_key("cam"): torch.randint(0, 256, (5, 3, 28, 28), dtype=torch.uint8),
                keys.STATE: torch.stack([t, -t], -1), keys.ACTION: torch.zeros(5, 3),
                ("next", keys.DONE): t.eq(4).unsqueeze(-1), ("next", keys.SUCCESS): t.eq(4).unsqueeze(-1),
            }, batch_size=[5]), task="toy/task", seed=e, success=True, instruction="reach")
    store = DemoStore(tmp_path / "demos")
    torch.manual_seed(0)
    actor = make_policy(config)
    save_policy(actor, tmp_path / "policy")
    starts = np.array([ep.start for ep in store.episodes])
    feats = probe.policy_tokens(tmp_path / "policy", store, starts)
    assert feats.shape[0] == 3 and feats.shape[1] % config.d_v == 0
    assert not np.allclose(feats[0], feats[1])  # each episode's own frame 0 (different images)
    again = probe.policy_tokens(tmp_path / "policy", store, starts[[2, 0]])  # row i's tokens, whatever the batch
    assert np.allclose(again, feats[[2, 0]], atol=1e-5)
