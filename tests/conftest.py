"""Shared pytest set-up: the `slow` marker, render-backend environment variables, one torch thread."""

from __future__ import annotations

import pytest
import torch

from geoalign_rl.rendering import configure_rendering

configure_rendering()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--runslow", action="store_true", default=False, help="also run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow"):
        return
    skip_slow = pytest.mark.skip(reason="slow: run with --runslow (make test-slow)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)


@pytest.fixture(autouse=True)
def one_thread():
    """Every test runs torch single-threaded (restored afterwards). The tests use tiny tensors, which
    gain nothing from intra-op threads, and on a shared 2-core machine the thread hand-off dominated:
    a tiny training step took 1.5 s with 2 threads against 0.03 s with 1."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def bright_square_batch(n, generator, low, high, size=32):
    """``n`` one-view images ``uint8 [n, 1, 3, size, size]``, black with one white 4x4 square centred at
    ``(x, y)`` drawn in ``[low, high)``, and those positions ``[n, 2]`` (float): a readout's toy target."""
    xy = torch.randint(low, high, (n, 2), generator=generator)
    images = torch.zeros(n, 1, 3, size, size, dtype=torch.uint8)
    for i, (x, y) in enumerate(xy.tolist()):
        images[i, 0, :, y - 2:y + 2, x - 2:x + 2] = 255
    return images, xy.float()


def write_aloha_shaped_store(root, lengths=(12, 9, 15), cameras=("cam_high", "cam_right_wrist"),
                             task="aloha/plate_top", oracle_dims=0, state_dim=14, action_dim=14, oracle_tcp=False,
                             metadata=None, calibration=False):
    """Writes random ALOHA-shaped episodes (14-D state and action, 28x28 uint8 cameras) to a store at ``root``
    (another robot's with ``state_dim``, ``action_dim``: ManiSkill's Panda has 16 and 7).

    With the tiny policy's horizon 16 most of their chunks are padded, which the training tests rely on.
    ``oracle_dims > 0``: the state has that many more (random) entries and the store says it was collected
    with ``--oracle``, as ``demos collect --oracle`` records the objects' poses (and ``--oracle-tcp`` with
    ``oracle_tcp``). ``metadata``: the collection record instead (e.g. ``{"rollouts": {...}}``).
    ``calibration``: each camera's intrinsic and extrinsic too, as the env serves them: a wide 28x28 pinhole
    (focal length 2.8 px, principal point at the centre) at the world origin looking along +z, so that most
    random poses in front of it fall inside its image.
    """
    from tensordict import TensorDict

    from geoalign_rl import keys
    from geoalign_rl.demos import DemoWriter

    g = torch.Generator().manual_seed(0)
    if metadata is None and oracle_dims:
        metadata = {"collect": {"oracle": True, **({"oracle_tcp": True} if oracle_tcp else {})}}
    with DemoWriter(root, metadata=metadata) as writer:
        for seed, T in enumerate(lengths):
            frames = {keys.STATE: torch.randn(T, state_dim + oracle_dims, generator=g),
                      keys.ACTION: torch.randn(T, action_dim, generator=g),
                      ("next", keys.DONE): torch.arange(T).eq(T - 1).unsqueeze(-1)}
            for cam in cameras:
                frames[keys.image_key(cam)] = torch.randint(0, 256, (T, 3, 28, 28), dtype=torch.uint8, generator=g)
                if calibration:
                    intrinsic = torch.tensor([[2.8, 0, 14], [0, 2.8, 14], [0, 0, 1]])
                    frames[keys.intrinsic_key(cam)] = intrinsic.expand(T, 3, 3).clone()
                    frames[keys.extrinsic_key(cam)] = torch.eye(4).expand(T, 4, 4).clone()
            writer.add_episode(TensorDict(frames, batch_size=[T]), task=task, seed=seed, success=True,
                               instruction="place the red block on top of the plate")
    return root


@pytest.fixture(scope="session")
def aloha_shaped_store(tmp_path_factory):
    """Three short random ALOHA-shaped episodes (lengths 12, 9, 15; cameras cam_high, cam_right_wrist)."""
    return write_aloha_shaped_store(tmp_path_factory.mktemp("demos"))
