"""Collection: config presets, scripted-expert collection with resume (toy env), no-expert errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from geoalign_rl import keys
from geoalign_rl.config import ConfigError
from geoalign_rl.demos import DemoStore
from geoalign_rl.demos import collection as collect_module
from geoalign_rl.demos.collection import CollectConfig, collect, register_policy_expert
from geoalign_rl.demos.validate import validate_store
from geoalign_rl.tasks import registry

TOY = "toy/count_to_three"


class CountEnv(EnvBase):
    """State counts the actions; solved at 3. Seeds are echoed like the project's envs do."""

    def __init__(self):
        super().__init__(batch_size=[])
        self.instruction = "count to three"
        self.max_episode_steps = 6
        self.observation_spec = Composite(
            {keys.OBSERVATION: Composite(image=Composite(cam=Bounded(0, 255, (3, 4, 4), dtype=torch.uint8)),
                                         state=Unbounded((1,))),
             keys.SUCCESS: Unbounded((1,), dtype=torch.bool), keys.SEED: Unbounded((1,), dtype=torch.int64)})
        self.action_spec = Bounded(-1, 1, (1,))
        self.reward_spec = Unbounded((1,))

    def _obs(self):
        image = torch.full((3, 4, 4), int(self.total * 10), dtype=torch.uint8)
        return TensorDict({keys.image_key("cam"): image, keys.STATE: torch.tensor([self.total]),
                           keys.SUCCESS: torch.tensor([self.total >= 3]), keys.SEED: torch.tensor([self.seed])}, [])

    def _reset(self, td):
        self.seed = int(td[keys.SEED]) if td is not None and keys.SEED in td.keys() else -1
        self.total = 0.0
        return self._obs().update({keys.DONE: torch.tensor([False]), keys.TERMINATED: torch.tensor([False])})

    def _step(self, td):
        self.total += float(td[keys.ACTION])
        out = self._obs()
        out.update({keys.REWARD: torch.zeros(1), keys.DONE: torch.tensor([False]), keys.TERMINATED: torch.tensor([False])})
        return out

    def _set_seed(self, seed):
        pass


def _odd_seeds_fail(env):
    # a scripted expert that solves even seeds and stalls on odd ones
    return lambda td: torch.ones(1) if int(td[keys.SEED]) % 2 == 0 else torch.zeros(1)


@pytest.fixture
def toy_task():
    registry.register_task(registry.TaskSpec(id=TOY, suite="toy", instruction="count to three", cameras=("cam",),
                                             max_episode_steps=6, control_mode="delta",
                                             factory=lambda spec, **kw: CountEnv()), replace=True)
    register_policy_expert(TOY, _odd_seeds_fail)
    yield TOY
    registry._REGISTRY.pop(TOY, None)
    collect_module._POLICY_EXPERTS.pop(TOY, None)


def test_presets_and_checks():
    assert CollectConfig.from_preset("cpu", task="maniskill/PickCube-v1").num == 5
    paper = CollectConfig.from_preset("paper", task="aloha/plate_left")
    assert (paper.num, paper.env_preset) == (10, "paper")
    assert CollectConfig.from_preset("paper", task="aloha/clear_tape", num=3).num == 3
    with pytest.raises(ConfigError, match="data regime"):
        CollectConfig.from_preset("paper", task="maniskill/PickCube-v1")
    with pytest.raises(ConfigError, match="max_attempts=2"):
        CollectConfig(task="maniskill/PickCube-v1", num=5, max_attempts=2)
    with pytest.raises(ConfigError, match="task='PickCube'"):
        CollectConfig(task="PickCube", num=1)
    assert CollectConfig.from_dict(CollectConfig(task="a/b", num=2, cameras=["x"]).to_dict()).cameras == ("x",)
    # the paper's regime names registered tasks: 3 x 40 + 5 x 10 demonstrations
    regime = collect_module.DATA_REGIMES["paper"]
    assert all(registry.get_task(t).suite == "aloha" for t in regime)
    assert sorted(regime.values()) == [10] * 5 + [40] * 3


def test_scripted_expert_collects_only_successes_and_resumes(toy_task, tmp_path):
    report = collect(CollectConfig(task=toy_task, num=2, seeds_per_round=10, depth=False), tmp_path)
    store = DemoStore(tmp_path)
    assert (report.episodes, store.num_episodes) == (2, 2)
    assert [e.seed for e in store.episodes] == [0, 2]
    assert all(e.success and e.instruction == "count to three" and e.length == 6 for e in store.episodes)
    assert validate_store(tmp_path) == []
    # resume: seeds already tried (0, 1, 2) are skipped, failures stay counted
    report = collect(CollectConfig(task=toy_task, num=3, depth=False), tmp_path)
    store = DemoStore(tmp_path)
    assert [e.seed for e in store.episodes] == [0, 2, 4]
    assert [a["seed"] for a in store.attempts] == [0, 1, 2, 3, 4]
    assert (report.added, report.attempts) == (1, 5)
    ep = store.episode(2)
    assert torch.equal(ep[keys.STATE].flatten(), torch.arange(6.0))  # state before each action


def test_max_attempts_stops_a_hopeless_collection(toy_task, tmp_path):
    collect_module._POLICY_EXPERTS[toy_task] = lambda env: (lambda td: torch.zeros(1))
    report = collect(CollectConfig(task=toy_task, num=2, max_attempts=4, depth=False), tmp_path)
    assert (report.episodes, report.attempts) == (0, 4)


def test_task_without_expert_is_a_clear_error(toy_task, tmp_path):
    collect_module._POLICY_EXPERTS.pop(toy_task)
    with pytest.raises(NotImplementedError, match="no expert for task 'toy/count_to_three'"):
        collect(CollectConfig(task=toy_task, num=1), tmp_path)
    with pytest.raises(KeyError, match="no task"):
        collect(CollectConfig(task="maniskill/NoSuchTask-v1", num=1), tmp_path)


def test_aloha_scripted_expert_five_demos_read_back_and_sample(tmp_path):
    # the test for the ALOHA suite: its scripted end-effector expert, replayed in joint space
    from geoalign_rl import keys
    from geoalign_rl.demos import ActionChunkSampler

    report = collect(CollectConfig(task="aloha/plate_left", num=5, cameras=("cam_high",), image_size=32), tmp_path)
    store = DemoStore(tmp_path)
    assert report.episodes == 5 and store.num_successes == 5 and validate_store(tmp_path) == []
    ep = store.episode(0)
    assert ep[keys.image_key("cam_high")].shape[1:] == (3, 32, 32) and ep[keys.ACTION].shape[1] == 14
    assert ep[keys.depth_key("cam_high")].dtype == torch.float32
    batch = ActionChunkSampler(store, horizon=16, batch_size=4, seed=0).sample()
    assert batch[keys.ACTION_CHUNK].shape == (4, 16, 14) and batch[keys.ACTION_IS_PAD].shape == (4, 16)


def test_cli_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys):
    from geoalign_rl.cli import main

    out = tmp_path / "store"
    assert main(["demos", "collect", "--task", "maniskill/PickCub-v1", "--out", str(out)]) == 2
    assert "close matches: ['maniskill/PickCube-v1'" in capsys.readouterr().err
    assert not out.exists()
    assert main(["demos", "collect", "--task", "maniskill/PickCube-v1", "--out", str(out), "--preset", "paper"]) == 2
    assert "data regime" in capsys.readouterr().err
    assert main(["demos", "import", str(tmp_path / "x.h5"), "--out", str(out)]) == 2
    assert main(["demos", "info", str(out)]) == 1
    assert "not a demonstration store" in capsys.readouterr().err


def test_the_oracle_observation_is_refused_before_collecting_for_a_task_without_it():
    from geoalign_rl.config import ConfigError
    from geoalign_rl.demos.collection import CollectConfig

    with pytest.raises(ConfigError, match="aloha/ and maniskill/ tasks only"):
        CollectConfig(task="libero_goal/open_the_top_drawer", num=1, oracle=True)
    with pytest.raises(ConfigError, match="oracle=True is invalid for 'PlugCharger-v1'"):
        CollectConfig(task="maniskill/PlugCharger-v1", num=1, oracle=True)
    assert CollectConfig(task="aloha/transfer_cube", num=1, oracle=True).env_overrides()["oracle"] is True
    assert CollectConfig(task="maniskill/PushCube-v1", num=1, oracle=True).env_overrides()["oracle"] is True


def test_noise_injection_perturbs_what_runs_and_keeps_the_experts_action(toy_task, tmp_path):
    """DART: the env executes the expert's action plus seeded correlated noise; the frame keeps the expert's."""
    from geoalign_rl.demos.recording import record_episode

    env = CountEnv()
    expert = lambda td: torch.full((1,), 0.5)  # noqa: E731
    clean, _ = record_episode(env, 0, policy=expert)
    noisy, _ = record_episode(env, 0, policy=expert, action_noise=0.2, noise_correlation=0.9)
    again, _ = record_episode(env, 0, policy=expert, action_noise=0.2, noise_correlation=0.9)
    assert torch.equal(noisy[keys.ACTION], clean[keys.ACTION])  # the labels are the expert's actions
    assert not torch.equal(noisy[keys.STATE], clean[keys.STATE])  # what ran was perturbed
    assert torch.equal(noisy[keys.STATE], again[keys.STATE])  # seeded by the episode's seed
    executed = torch.diff(noisy[keys.STATE].flatten(), append=torch.tensor([env.total]))  # the state sums them
    noise = executed - 0.5
    assert 0.02 < noise.abs().mean() < 1.0 and torch.corrcoef(torch.stack([noise[:-1], noise[1:]]))[0, 1] > 0
    replayed, _ = record_episode(env, 0, actions=torch.full((6, 1), 0.5), action_noise=0.2, noise_dims=[])
    assert torch.equal(replayed[keys.STATE], clean[keys.STATE])  # no dim perturbed: the clean run
    with pytest.raises(ValueError, match="noise_correlation=1"):
        record_episode(env, 0, policy=expert, action_noise=0.1, noise_correlation=1)
    with pytest.raises(ValueError, match="noise_dims"):
        record_episode(env, 0, policy=expert, action_noise=0.1, noise_dims=[3])
    with pytest.raises(ConfigError, match="action_noise"):
        CollectConfig(task="maniskill/PickCube-v1", num=1, action_noise=0.1)
    report = collect(CollectConfig(task=toy_task, num=1, depth=False, action_noise=0.05), tmp_path)
    assert report.episodes == 1


def test_camera_zoom_is_for_aloha_tasks_and_a_top_up_keeps_the_stores_zoom(tmp_path):
    from geoalign_rl.demos import DemoWriter
    from tests.conftest import write_aloha_shaped_store

    with pytest.raises(ConfigError, match="camera zoom exists for the MuJoCo"):
        CollectConfig(task="maniskill/PickCube-v1", num=1, camera_zoom={"base_camera": 2.0})
    root = write_aloha_shaped_store(tmp_path / "zoomed", task="aloha/transfer_cube")
    with DemoWriter(root, metadata={"collect": {"camera_zoom": {"cam_high": 2.0}}}):
        pass
    # refused before any env is built or the manifest is touched: the episodes were recorded zoomed
    before = (root / "manifest.json").read_text()
    with pytest.raises(ConfigError, match=r"camera_zoom=None is invalid .*: expected \{'cam_high': 2.0\}, what its 3 episodes"):
        collect(CollectConfig(task="aloha/transfer_cube", num=5), root)
    with pytest.raises(ConfigError, match="camera_zoom=\\{'cam_high': 3.0\\} is invalid"):
        collect(CollectConfig(task="aloha/transfer_cube", num=5, camera_zoom={"cam_high": 3.0}), root)
    assert (root / "manifest.json").read_text() == before


def test_perturbed_starts_are_planned_from_and_kept_by_a_top_up(tmp_path):
    """--start-noise: the expert plans from the perturbed start (its replay succeeds from there), the
    store's first frames leave the fixed pose, and a top-up with another noise is refused."""
    from geoalign_rl.config import ConfigError
    from geoalign_rl.demos import DemoStore
    from geoalign_rl.envs.aloha import START_ARM_POSE

    with pytest.raises(ConfigError, match="start_pose_noise=0.1 is invalid: expected 0 for 'maniskill/PickCube-v1'"):
        CollectConfig(task="maniskill/PickCube-v1", num=1, start_pose_noise=0.1)
    root = tmp_path / "perturbed"
    report = collect(CollectConfig(task="aloha/transfer_cube", num=2, cameras=(), depth=False, oracle=True,
                                   start_pose_noise=0.1), root)
    assert report.episodes == 2
    store = DemoStore(root)
    nominal = np.asarray(START_ARM_POSE[:6])
    for episode in range(2):
        first = store.episode(episode)[keys.STATE][0].numpy()
        assert np.abs(first[:6] - nominal).max() > 0.02  # the left arm starts off the fixed pose
    with pytest.raises(ConfigError, match="start_pose_noise=0.2 is invalid for"):
        collect(CollectConfig(task="aloha/transfer_cube", num=3, cameras=(), depth=False, oracle=True,
                              start_pose_noise=0.2), root)
    with pytest.raises(ConfigError, match="action_noise=0.02 is invalid for"):  # nor another DART noise
        collect(CollectConfig(task="aloha/transfer_cube", num=3, cameras=(), depth=False, oracle=True,
                              start_pose_noise=0.1, action_noise=0.02), root)
    assert DemoStore(root).num_episodes == 2


def test_oracle_tcp_demonstrations_hold_the_tcp_entries_and_are_refused_where_they_do_not_exist(tmp_path):
    from geoalign_rl.config import ConfigError
    from geoalign_rl.demos import DemoStore

    for task, oracle in (("maniskill/PushCube-v1", True), ("aloha/transfer_cube", False)):
        with pytest.raises(ConfigError, match="oracle_tcp=True is invalid"):
            CollectConfig(task=task, num=1, oracle=oracle, oracle_tcp=True)
    root = tmp_path / "tcp"
    collect(CollectConfig(task="aloha/transfer_cube", num=1, cameras=(), depth=False, oracle=True, oracle_tcp=True), root)
    store = DemoStore(root)
    state = store.episode(0)[keys.STATE]
    assert state.shape[-1] == 14 + 13 + 6  # joints, the cube's pose (7) and yaw harmonics (6), two TCPs (3 each)
    assert store.manifest["collection"]["collect"]["oracle_tcp"] is True
    # the same --out without --oracle-tcp is refused, however many episodes it already has
    with pytest.raises(ConfigError, match=r"oracle_tcp=False is invalid for .*: expected True, what its 1 episodes"):
        collect(CollectConfig(task="aloha/transfer_cube", num=1, cameras=(), depth=False, oracle=True), root)
