"""The resumable, sharded training loader."""

from __future__ import annotations

import torch

from momworld.training.datamodule import ResumableLoader, ShardedEpochSampler


def test_shards_cover_the_epoch_once_with_equal_lengths():
    shards = [ShardedEpochSampler(10, shuffle=True, seed=3, num_replicas=3, rank=r)
              for r in range(3)]
    for s in shards:
        s.set_epoch(2)
    parts = [list(s) for s in shards]
    assert [len(p) for p in parts] == [4, 4, 4]  # 10 padded to 12
    seen = sorted(i for p in parts for i in p)
    assert set(seen) == set(range(10)) and len(seen) == 12  # two indices repeat as padding


def test_order_depends_on_seed_and_epoch_only():
    a = ShardedEpochSampler(50, shuffle=True, seed=1)
    b = ShardedEpochSampler(50, shuffle=True, seed=1)
    first = list(a)
    assert first == list(b) and first != list(range(50))
    a.set_epoch(1)
    assert list(a) != first
    assert list(ShardedEpochSampler(7, shuffle=False, seed=9)) == list(range(7))


def _loader(n: int = 10, batch: int = 3) -> ResumableLoader:
    data = torch.arange(n)
    return ResumableLoader(data, ShardedEpochSampler(n, shuffle=True, seed=0), batch)


def test_loader_resumes_mid_epoch_with_the_unseen_batches():
    full = _loader()
    full.sampler.set_epoch(4)
    expected = [b.tolist() for b in full]

    interrupted = _loader()
    interrupted.sampler.set_epoch(4)
    it = iter(interrupted)
    seen = [next(it).tolist(), next(it).tolist()]
    state = interrupted.state_dict()
    assert state == {"epoch": 4, "batches": 2}

    resumed = _loader()
    resumed.load_state_dict(state)
    rest = [b.tolist() for b in resumed]
    assert seen + rest == expected
    assert resumed.state_dict() == {"epoch": 4, "batches": 4}
    assert [b.tolist() for b in resumed] == expected  # the skip applies to one pass only
