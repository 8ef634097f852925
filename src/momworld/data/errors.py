"""Errors about a user's data: each message is one line that names the file and what to do.

Every data error is a `DataError` (a `ValueError`), so a command can report any of them as a
user's mistake. A damaged or changed scene file is a `SceneFileError`, which is also a
`DatasetError`: the data folder cannot make its samples.
"""

from __future__ import annotations

__all__ = ["DataError", "DatasetError", "REPAIR_HINT"]

# how a damaged scene file is repaired: `generate` keeps the scenes whose file hash matches the
# manifest and makes the others again, byte for byte
REPAIR_HINT = "re-run `momworld generate` with the same arguments (same --out) to repair it"


class DataError(ValueError):
    """A data folder, scene file, vocabulary or target cache is unusable as it is.

    The message stays one line when a DataLoader worker re-raises the error in the main process
    (torch builds it again from "Caught ... Original Traceback ..." text): the original
    message, the traceback's last line, is kept."""

    def __init__(self, message: object = "", *args: object) -> None:
        super().__init__(_original_message(str(message)), *args)


def _original_message(message: str) -> str:
    if "\nOriginal Traceback" not in message:
        return message
    last = message.rstrip().splitlines()[-1]
    name, sep, rest = last.partition(": ")
    return rest if sep and name.replace(".", "").replace("_", "").isalnum() else last


class DatasetError(DataError):
    """A data folder cannot make the requested samples (split, horizons, scene files)."""
