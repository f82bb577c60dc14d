"""The actor refuses observations it would turn into garbage: a non-finite state, a float image,
an image of the wrong size, a state of the wrong width or dtype; the error names the key."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict

from geoalign_rl import keys, make_policy
from geoalign_rl.policy.actor import tiny_config


@pytest.fixture(scope="module")
def cfg():
    return tiny_config()


@pytest.fixture(scope="module")
def actor(cfg):
    return make_policy(cfg)


def _obs(cfg, batch=(2,), size=(28, 28)):
    g = torch.Generator().manual_seed(0)
    td = TensorDict({keys.image_key(c): torch.randint(0, 256, (*batch, 3, *size), dtype=torch.uint8, generator=g)
                     for c in cfg.camera_names}, list(batch))
    td[keys.STATE] = torch.randn(*batch, cfg.state_dim, generator=g)
    td[keys.INSTRUCTION] = "pick the cube"
    return td


def _one_line(err: pytest.ExceptionInfo) -> str:
    message = str(err.value)
    assert "\n" not in message
    return message


def test_valid_observation_passes(actor, cfg):
    with torch.no_grad():
        assert actor(_obs(cfg))[keys.ACTION_CHUNK].shape == (2, cfg.horizon, cfg.action_dim)


def test_nan_state_is_refused(actor, cfg):
    td = _obs(cfg)
    td[keys.STATE][0, 1] = float("nan")
    td[keys.STATE][1, 2] = float("inf")
    with pytest.raises(ValueError) as err:
        actor(td)
    message = _one_line(err)
    assert str(keys.STATE) in message and "2 non-finite" in message


@pytest.mark.parametrize("batch", [(), (2,), (2, 3)])
def test_float_image_is_refused(actor, cfg, batch):
    td = _obs(cfg, batch)
    cam = cfg.camera_names[1]
    td[keys.image_key(cam)] = td[keys.image_key(cam)].float() / 255
    with pytest.raises(ValueError) as err:
        actor(td)
    message = _one_line(err)
    assert str(keys.image_key(cam)) in message and "float32" in message and "uint8" in message


def test_wrong_image_size_is_refused(actor, cfg):
    with pytest.raises(ValueError) as err:
        actor(_obs(cfg, size=(32, 32)))
    message = _one_line(err)
    assert str(keys.image_key(cfg.camera_names[0])) in message
    assert "[2, 3, 32, 32]" in message and "28, 28" in message


def test_channels_last_image_is_refused(actor, cfg):
    td = _obs(cfg)
    cam = cfg.camera_names[0]
    td[keys.image_key(cam)] = td[keys.image_key(cam)].permute(0, 2, 3, 1).contiguous()[:, :28, :28]
    with pytest.raises(ValueError, match=re.escape(str(keys.image_key(cam)))):
        actor(td)


@pytest.mark.parametrize("state", [torch.zeros(2, 4), torch.zeros(2, 5, dtype=torch.long)], ids=["width", "dtype"])
def test_wrong_state_is_refused(actor, cfg, state):
    td = _obs(cfg)
    td[keys.STATE] = state
    with pytest.raises(ValueError) as err:
        actor(td)
    message = _one_line(err)
    assert str(keys.STATE) in message and f"{cfg.state_dim}]" in message


def test_state_only_actor_checks_the_state():
    cfg = tiny_config(variant="rgb_only", camera_names=(), oracle_state=True)
    actor = make_policy(cfg)
    td = TensorDict({keys.STATE: torch.zeros(3, cfg.state_dim), keys.INSTRUCTION: "go"}, [3])
    with torch.no_grad():
        assert actor(td.clone())[keys.ACTION_CHUNK].shape == (3, cfg.horizon, cfg.action_dim)
    td[keys.STATE][2, 0] = float("nan")
    with pytest.raises(ValueError, match="1 non-finite"):
        actor(td)
