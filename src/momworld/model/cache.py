"""Scene-independent values cached for inference: the cache key holds every tensor a value was
computed from (storage and in-place version), so an optimiser step, `load_state_dict` or a
move to another device recomputes it. Values are cached only with gradients off, where the
cached tensor is what the call would compute anyway (same ops on the same inputs: bitwise)."""

from __future__ import annotations

from collections.abc import Callable, Hashable, Iterable

import torch

__all__ = ["InferenceCache"]


class InferenceCache:
    """A few values keyed by (name, the tensors they depend on); at most `size` kept."""

    enabled = True  # False: every get computes (benchmarks time the uncached call with it)

    def __init__(self, size: int = 16) -> None:
        self.size = size
        self._values: dict[Hashable, torch.Tensor] = {}

    def get(self, name: Hashable, tensors: Iterable[torch.Tensor],
            compute: Callable[[], torch.Tensor]) -> torch.Tensor:
        """compute() with gradients on; else the cached value of compute() for `name` and the
        current state of `tensors`."""
        if torch.is_grad_enabled() or not InferenceCache.enabled:
            return compute()
        key = (name, tuple((t.data_ptr(), t._version, t.device) for t in tensors))
        value = self._values.get(key)
        if value is None:
            if len(self._values) >= self.size:
                self._values.clear()
            value = self._values[key] = compute()
        return value
