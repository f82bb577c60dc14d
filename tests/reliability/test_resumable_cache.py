"""`geoalign geometry cache` resumes a build that was killed or failed, and leaves no temporary
directory behind once done: the frames done so far are kept in `.CACHE.partial` and reused when the
same encoder and images come back; other inputs start over."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import torch

from geoalign_rl.geometry.cache import build_feature_cache
from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder

N = 10


def _encoder(seed: int = 0) -> GEPEncoder:
    torch.manual_seed(seed)
    return GEPEncoder(GEPConfig.from_preset("cpu", image_size=28, precision="float32"))


def _images() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (N, 2, 3, 28, 28), dtype=np.uint8)


def _count_frames(enc: GEPEncoder, fail_on_call: int | None = None) -> list[int]:
    """Wraps ``enc.features``: the returned list grows by each batch's frame count; call ``fail_on_call`` raises."""
    seen: list[int] = []
    features = enc.features

    def counted(batch):
        if fail_on_call is not None and len(seen) + 1 == fail_on_call:
            raise RuntimeError("interrupted")
        seen.append(batch.shape[0])
        return features(batch)

    enc.features = counted
    return seen


def _reference(enc: GEPEncoder, images: np.ndarray, batch_size: int) -> np.ndarray:
    """The features computed in one go, batch by batch as the cache does (equal bytes expected)."""
    enc.eval()
    with torch.no_grad():
        return np.concatenate([enc.features(torch.as_tensor(images[i : i + batch_size])).numpy().astype(np.float16)
                               for i in range(0, len(images), batch_size)])


def _assert_complete(tmp_path, out, expected):
    assert np.array_equal(np.load(out / "features.npy"), expected)
    assert sorted(p.name for p in out.iterdir()) == ["features.npy", "meta.json"]
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")], "a temporary directory was left behind"


def test_a_failed_build_resumes_where_it_stopped(tmp_path):
    images, out = _images(), tmp_path / "cache"
    enc = _encoder()
    _count_frames(enc, fail_on_call=3)
    with pytest.raises(RuntimeError, match="interrupted"):
        build_feature_cache(enc, images, out, batch_size=2)
    assert not out.exists()
    enc = _encoder()
    seen = _count_frames(enc)
    build_feature_cache(enc, images, out, batch_size=2)
    assert sum(seen) == N - 4  # the two batches done before the failure are not computed again
    _assert_complete(tmp_path, out, _reference(_encoder(), images, 2))


def test_a_partial_build_of_another_encoder_starts_over(tmp_path):
    images, out = _images(), tmp_path / "cache"
    enc = _encoder(seed=0)
    _count_frames(enc, fail_on_call=3)
    with pytest.raises(RuntimeError):
        build_feature_cache(enc, images, out, batch_size=2)
    other = _encoder(seed=1)
    seen = _count_frames(other)
    build_feature_cache(other, images, out, batch_size=2)
    assert sum(seen) == N
    _assert_complete(tmp_path, out, _reference(_encoder(seed=1), images, 2))


_KILLED_SCRIPT = textwrap.dedent(
    """
    import sys, time
    import numpy as np, torch
    from geoalign_rl.geometry.cache import build_feature_cache
    from geoalign_rl.models.gep_encoder import GEPConfig, GEPEncoder

    torch.set_num_threads(1)  # as the tests' process (conftest), so the frames come out bit-identical
    torch.manual_seed(0)
    enc = GEPEncoder(GEPConfig.from_preset("cpu", image_size=28, precision="float32"))
    features = enc.features
    def slow(batch):
        time.sleep(0.3)
        return features(batch)
    enc.features = slow
    build_feature_cache(enc, np.load(sys.argv[1], mmap_mode="r"), sys.argv[2], batch_size=1)
    """
)


def test_a_build_killed_mid_way_resumes(tmp_path):
    images, out = _images(), tmp_path / "cache"
    np.save(tmp_path / "images.npy", images)
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_SCRIPT, str(tmp_path / "images.npy"), str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    progress = tmp_path / ".cache.partial" / "progress.json"
    deadline = time.monotonic() + 240
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            if progress.is_file() and json.loads(progress.read_text())["frames_done"] >= 3:
                break
            time.sleep(0.05)
        assert proc.poll() is None, f"the build was not killed mid-way: {proc.stderr.read().decode()[-2000:]}"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    done = json.loads(progress.read_text())["frames_done"]
    assert 3 <= done < N and not out.exists()
    enc = _encoder()
    seen = _count_frames(enc)
    build_feature_cache(enc, np.load(tmp_path / "images.npy", mmap_mode="r"), out, batch_size=1)
    assert sum(seen) == N - done
    (tmp_path / "images.npy").unlink()
    _assert_complete(tmp_path, out, _reference(_encoder(), images, 1))
