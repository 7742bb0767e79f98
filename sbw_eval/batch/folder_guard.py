"""A batch folder is the user's: the engine follows no symbolic link of its own state.

A ``.sbw-batch`` (or its ``tmp``) that is a symbolic link, or a lock file that
is one, would make the engine write where the link points — a lock opened
with ``O_CREAT`` and truncated to a PID destroys its target.  Both are
refused with one line naming the link; the target is not touched.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from sbw_eval.batch.layout import STATE_DIR
from sbw_eval.errors import ConfigFileError


def refuse_symlinked_state(out: Path) -> None:
    """Refuse a batch folder whose ``.sbw-batch`` or ``.sbw-batch/tmp`` is a symbolic link.

    Raises
    ------
    ConfigFileError
        Naming the link.
    """
    for sub in (out / STATE_DIR, out / STATE_DIR / "tmp"):
        if sub.is_symlink():
            raise ConfigFileError(
                str(sub),
                "is a symbolic link; the batch keeps its state in a plain folder of its own "
                "(remove the link)",
            )


def open_lock_file(path: Path) -> int:
    """Open (or create) a lock file without following a symbolic link; its descriptor.

    Raises
    ------
    ConfigFileError
        ``path`` is a symbolic link (or not a regular file); nothing is opened.
    """
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise ConfigFileError(
                str(path),
                "is a symbolic link; the batch lock must be a plain file (remove the link)",
            ) from None
        raise ConfigFileError(str(path), f"cannot open the batch lock ({err.strerror})") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise ConfigFileError(str(path), "is not a plain file; the batch lock must be one")
    return fd
