"""A run with a `worker_pool` whose tasks never end: each worker writes a file every 50 ms.

Usage: python pool_child.py CONTEXT FOLDER (CONTEXT: spawn or forkserver). The test kills this
process and checks that its workers stop writing and are gone."""

import multiprocessing
import sys
import time
from pathlib import Path

from momworld.data.process_guard import worker_pool


def write_forever(folder: str, worker: int) -> None:
    for i in range(10**9):
        (Path(folder) / f"w{worker}-{i:06d}").write_bytes(b"")
        time.sleep(0.05)


if __name__ == "__main__":
    context, folder = multiprocessing.get_context(sys.argv[1]), sys.argv[2]
    with worker_pool(2, context) as pool:
        futures = [pool.submit(write_forever, folder, k) for k in range(2)]
        for future in futures:
            future.result()
