"""
Files that readers never see half-written: a write goes to a partial file beside its target, renamed over it when
complete (checkpoints, evaluations, run records, studies, league snapshots).
"""

import os
import re
import uuid
from pathlib import Path
from typing import Any, Callable, Optional, Union

#: what names a partial file of :func:`replace_atomically`, after its random hex part
PARTIAL_MARK = ".partial"
_PARTIAL_NAME = re.compile(r"^\..+\.[0-9a-f]{32}" + re.escape(PARTIAL_MARK) + r"(\.[^.]+)?$")


def remove_partials(folder: Union[str, Path]) -> list[Path]:
    """
    Delete the partial files that killed :func:`replace_atomically` calls left in ``folder`` (not below it). Call it
    only where no write is in flight, e.g. a run folder before its training continues.

    :param folder: the folder.
    :return: the deleted files.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = [path for path in sorted(folder.iterdir()) if path.is_file() and _PARTIAL_NAME.match(path.name)]
    for path in removed:
        path.unlink()
    return removed


def replace_atomically(path: Union[str, Path], write: Callable[[Path], Any], partial_suffix: Optional[str] = None) -> Path:
    """
    Replace ``path`` with what ``write`` writes, so that a reader (``git add``, a resumed run, another worker) sees the
    previous file or the new one, never half a file, and a failed or killed write leaves the previous file as it was.
    ``write`` writes a partial file beside ``path`` (same folder, so the same file system and an atomic rename), which
    is then renamed over ``path``; a partial left by an exception is removed.

    :param path: the file to replace (created when missing; its folder must exist).
    A kill (SIGKILL, a lost machine) leaves the partial behind, under a name no other write reuses:
    :func:`remove_partials` clears a folder of them (``train.py --resume`` does, for its run folder).

    :param write: called once with the partial file's path; its return value is ignored.
    :param partial_suffix: the partial file's suffix (``path``'s own by default), so that it reads as what it holds.
    :return: ``path``.
    """
    path = Path(path)
    # unique per call: two writers of one file (two tuning workers, two campaign invocations) never share a partial
    suffix = path.suffix if partial_suffix is None else partial_suffix
    partial = path.with_name(f".{path.stem}.{uuid.uuid4().hex}{PARTIAL_MARK}{suffix}")
    try:
        write(partial)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return path
