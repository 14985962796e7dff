"""Episode reward sums and lengths kept on the device, so the rollout never waits for a host read.

rsl-rl's ``Logger.process_env_step`` reads the finished worlds back at every env step (``nonzero`` and
two ``.cpu()`` copies), so the CPU waits for each GPU step before it can queue the next policy forward.
``EpisodeStats`` keeps the same statistics, the reward sums and lengths of the last ``capacity``
finished episodes (rsl-rl's ``deque(maxlen=100)``), in device ring buffers; ``read()`` brings them to
the host once per iteration, in the order rsl-rl's deque holds them.
"""

from __future__ import annotations

import torch


class EpisodeStats:
    """Running reward sum and length per world, and a ring of the last ``capacity`` finished episodes."""

    def __init__(self, num_envs: int, device: torch.device | str, capacity: int = 100) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.reward_sum = torch.zeros(num_envs, dtype=torch.float, device=device)
        self.length = torch.zeros(num_envs, dtype=torch.float, device=device)
        # One slot more than the ring: the worlds that did not finish write there, so the scatter below
        # needs no mask (a mask would be a data-dependent shape, i.e. a host read).
        self._rewards = torch.zeros(capacity + 1, dtype=torch.float, device=device)
        self._lengths = torch.zeros(capacity + 1, dtype=torch.float, device=device)
        self._finished = torch.zeros((), dtype=torch.long, device=device)  # episodes finished so far

    def add(self, rewards: torch.Tensor, dones: torch.Tensor) -> None:
        """One env step: ``rewards`` (num_envs,) added to the running sums; the ``dones`` worlds' episodes
        go into the ring in world order (as rsl-rl extends its deque) and their sums restart."""
        self.reward_sum += rewards.reshape(-1)
        self.length += 1
        done = dones.reshape(-1) > 0
        slot = ring_slots(done, self._finished, self.capacity)
        self._rewards.scatter_(0, slot, self.reward_sum)
        self._lengths.scatter_(0, slot, self.length)
        self._finished += done.sum()
        self.reward_sum.masked_fill_(done, 0.0)
        self.length.masked_fill_(done, 0.0)

    def read(self) -> tuple[list[float], list[float]]:
        """(reward sums, lengths) of the last ``capacity`` finished episodes, oldest first: one host read."""
        cap = self.capacity
        # The count itself may pass float32's exact integers (2**24) in a long run; these two do not.
        filled, head = torch.stack([self._finished.clamp(max=cap), self._finished % cap])
        filled, head, *values = torch.cat(
            [filled.reshape(1).float(), head.reshape(1).float(), self._rewards[:-1], self._lengths[:-1]]
        ).tolist()
        filled, start = int(filled), int(head)  # start: the oldest slot once the ring has wrapped
        rewards, lengths = values[:cap], values[cap:]
        if filled < cap:
            return rewards[:filled], lengths[:filled]
        return rewards[start:] + rewards[:start], lengths[start:] + lengths[:start]


def ring_slots(done: torch.Tensor, finished: torch.Tensor, capacity: int) -> torch.Tensor:
    """Where each world's episode goes in a ring of ``capacity`` that has taken ``finished`` so far: the
    finished worlds in world order, the others to the spare slot ``capacity``. Of more than ``capacity``
    finishing at once only the last ones get a slot (as a deque keeps them): no two share one, since on
    a GPU which of two writes to one slot lands is undefined."""
    rank = torch.cumsum(done, 0)  # 1, 2, ... over this step's finished worlds
    keep = done & (rank > rank[-1] - capacity)
    return torch.where(keep, (finished + rank - 1) % capacity, capacity)
