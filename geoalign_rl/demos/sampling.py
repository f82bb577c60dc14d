"""Training batches from a demonstration store: one observation, the next ``H`` actions, a pad mask.

:class:`ActionChunkSampler` draws frames uniformly over all committed frames (so the last steps of
every episode are trained on too, as in LeRobot), reads their observations from the memory-mapped
store, and builds the action-chunk target of horizon ``H`` (16 in the paper, Table
``tab:training_config``: "16 steps, delta indices 0--15") with TorchRL's
:class:`~torchrl.envs.transforms.ActionChunkTransform` over the episode window: ``a[t], ...,
a[t+H-1]`` is cut at the episode's end, the missing steps repeat the last action and are flagged
``True`` in ``keys.ACTION_IS_PAD`` (the mask :math:`m_t` of the paper's flow-matching loss).

Only the ``H`` actions of a window are read (from an in-memory copy of the actions), never ``H``
observations: images are gathered for the ``B`` sampled frames alone. For whole observation
sequences use :meth:`DemoStore.replay_buffer` (TorchRL's :class:`~torchrl.data.SliceSampler`).

Example:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from geoalign_rl import keys
    >>> from geoalign_rl.demos import DemoStore, DemoWriter
    >>> root = tempfile.mkdtemp()
    >>> with DemoWriter(root) as w:
    ...     for T in (3, 20):
    ...         _ = w.add_episode(TensorDict({keys.STATE: torch.zeros(T, 2),
    ...             keys.ACTION: torch.arange(T).float().unsqueeze(-1),
    ...             ("next", keys.DONE): torch.arange(T).eq(T - 1).unsqueeze(-1)}, batch_size=[T]),
    ...             task="toy", seed=T, success=True, instruction="count")
    >>> sampler = ActionChunkSampler(DemoStore(root), horizon=16, batch_size=4, seed=0)
    >>> batch = sampler.sample()
    >>> batch[keys.ACTION_CHUNK].shape, batch[keys.ACTION_IS_PAD].shape
    (torch.Size([4, 16, 1]), torch.Size([4, 16]))
    >>> first = sampler.sample_at(torch.tensor([0]))  # frame 0 of the 3-step episode
    >>> first[keys.ACTION_CHUNK][0, :5, 0], first[keys.ACTION_IS_PAD][0, :5]
    (tensor([0., 1., 2., 2., 2.]), tensor([False, False, False,  True,  True]))
"""

from __future__ import annotations

from typing import Iterator, Sequence

import torch
from tensordict import NonTensorStack, TensorDict

from geoalign_rl import keys
from geoalign_rl.demos.store import DemoStore, DemoStoreError

__all__ = ["ActionChunkSampler"]

# Most elements of the [b, H, H, action_dim] window tensor that one pass of the chunk transform builds.
_WINDOW_ELEMENTS = 1 << 24


class ActionChunkSampler:
    """Samples ``[B]`` batches of observation + action chunk + pad mask from a :class:`DemoStore`.

    Args:
        store: the demonstrations.
        horizon: chunk length ``H``.
        batch_size: default number of frames per :meth:`sample`.
        seed: seed of the sampler's own generator (``None``: nondeterministic).
        obs_keys: observation keys to read (default: every key under ``keys.OBSERVATION``);
            e.g. drop depth for an RGB-only policy, which also skips reading it from disk.
        successful_only: sample only from episodes whose ``success`` is True.
        episodes: sample only from these episode indices (e.g. a held-out validation split);
            ``None``: every episode.
    """

    def __init__(
        self,
        store: DemoStore,
        horizon: int = 16,
        batch_size: int = 32,
        seed: int | None = None,
        obs_keys: Sequence[tuple[str, ...]] | None = None,
        successful_only: bool = True,
        episodes: Sequence[int] | None = None,
    ) -> None:
        from torchrl.envs.transforms import ActionChunkTransform

        if horizon < 1:
            raise ValueError(f"horizon={horizon} is invalid: expected a positive integer")
        if batch_size < 1:
            raise ValueError(f"batch_size={batch_size} is invalid: expected a positive integer")
        self.store = store
        self.horizon = int(horizon)
        self.batch_size = int(batch_size)
        chosen = None if episodes is None else {int(i) for i in episodes}
        if chosen is not None and not chosen <= set(range(store.num_episodes)):
            raise ValueError(f"episodes {sorted(chosen - set(range(store.num_episodes)))} are not in {store.root}: "
                             f"expected indices in [0, {store.num_episodes})")
        episodes = [e for e in store.episodes if (e.success or not successful_only)
                    and (chosen is None or e.index in chosen)]
        if not episodes:
            raise DemoStoreError(
                f"{store.root} has no {'successful ' if successful_only else ''}episodes to sample from"
            )
        # Rows that may be sampled, and for each row the last row of its episode.
        self._rows = torch.cat([torch.arange(e.start, e.stop) for e in episodes])
        self._last = torch.zeros(store.num_frames, dtype=torch.int64)
        self._instruction = [""] * store.num_episodes
        for e in store.episodes:
            self._last[e.start : e.stop] = e.stop - 1
            self._instruction[e.index] = e.instruction
        self._actions = store.frames[keys.ACTION].clone()  # small: [N, action_dim] in memory
        frames = store.frames
        if obs_keys is None:
            obs_keys = [
                (keys.OBSERVATION, *k) if isinstance(k, tuple) else (keys.OBSERVATION, k)
                for k in frames[keys.OBSERVATION].keys(include_nested=True, leaves_only=True)
            ]
        missing = [k for k in obs_keys if k not in frames.keys(include_nested=True, leaves_only=True)]
        if missing:
            raise KeyError(f"obs_keys {missing} are not in the store: it has {sorted(store.schema)}")
        self.obs_keys = list(obs_keys)
        self._chunk = ActionChunkTransform(self.horizon, action_key=keys.ACTION, chunk_key=keys.ACTION_CHUNK,
                                           pad_key=keys.ACTION_IS_PAD, done_key=keys.DONE)
        self._generator = torch.Generator()
        if seed is not None:
            self._generator.manual_seed(int(seed))
        else:
            self._generator.seed()

    def __len__(self) -> int:
        """Number of frames that can be sampled."""
        return int(self._rows.numel())

    @property
    def rows(self) -> torch.Tensor:
        """The store rows that can be sampled, ``[len(self)]`` int64."""
        return self._rows

    def sample(self, batch_size: int | None = None, generator: torch.Generator | None = None) -> TensorDict:
        """A batch of ``batch_size`` frames drawn uniformly (with replacement).

        Args:
            generator: draw from this generator instead of the sampler's own (a trainer that
                checkpoints its generator resumes with the same data order).
        """
        n = self.batch_size if batch_size is None else int(batch_size)
        pick = torch.randint(len(self), (n,), generator=self._generator if generator is None else generator)
        return self.sample_at(self._rows[pick])

    def sample_at(self, rows: torch.Tensor) -> TensorDict:
        """The batch for the given frame ``rows`` of the store (``[B]`` int64)."""
        rows = torch.as_tensor(rows, dtype=torch.int64)
        # The transform builds the chunk of every step of a window ([b, H, H, action_dim]) and only the
        # first is kept, so rows go through it in pieces of bounded size (the 17k frames of a transfer_cube
        # store at H = 100 took 10 GB in one pass).
        piece = max(1, _WINDOW_ELEMENTS // (self.horizon * self.horizon * self._actions.shape[-1]))
        chunks, pads = zip(*(self._first_chunks(part) for part in rows.split(piece)))
        # Only the sampled frames' observations are read from the memory map (one copy).
        frames = self.store.frames.select(*self.obs_keys, keys.EPISODE, keys.STEP)[rows]
        batch = frames.apply(lambda x: x.as_subclass(torch.Tensor))
        batch.set(keys.ACTION, self._actions[rows])  # [B, action_dim]
        batch.set(keys.ACTION_CHUNK, torch.cat(chunks))  # [B, H, action_dim]
        batch.set(keys.ACTION_IS_PAD, torch.cat(pads))  # [B, H]
        episode = batch[keys.EPISODE].tolist()
        batch.set(keys.INSTRUCTION, NonTensorStack(*[self._instruction[e] for e in episode], batch_size=[len(episode)]))
        return batch

    def _first_chunks(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The chunk ``[b, H, action_dim]`` and its padding mask ``[b, H]`` starting at each of ``rows``."""
        last = self._last[rows]  # [b] last row of each sampled frame's episode
        window = torch.minimum(rows[:, None] + torch.arange(self.horizon), last[:, None])  # [b, H]
        windows = TensorDict(
            {
                keys.ACTION: self._actions[window],  # [b, H, action_dim]
                ("next", keys.DONE): (window == last[:, None]).unsqueeze(-1),  # [b, H, 1] episode end
            },
            batch_size=window.shape,
        )
        windows = self._chunk(windows)  # chunks for every step of each window; the first is ours
        # copies: a view would keep each piece's whole [b, H, H, action_dim] storage alive
        return windows[keys.ACTION_CHUNK][:, 0].clone(), windows[keys.ACTION_IS_PAD][:, 0].clone()

    def __iter__(self) -> Iterator[TensorDict]:
        while True:
            yield self.sample()
