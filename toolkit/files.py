"""Atomic writes, folder swaps, output locks and content hashes: nothing half-written is ever left behind.

Every file the toolkit writes goes through a temp file in the target's folder and one rename;
a folder of many files (a dataset) is written whole beside the old one and switched in with
one rename. An output folder is claimed with an exclusive lock, so a second process writing
the same folder gets a one-line error instead of interleaving its files with the first's.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator


class OutputError(ValueError):
    """An output path that must not be written (one `error: PATH: message` line in the CLI)."""

    def __init__(self, path: str | os.PathLike, message: str):
        self.path, self.message = Path(path), message
        super().__init__(f"{path}: {message}")


def _umask() -> int:
    """The process umask (read by setting and restoring it; there is no getter)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write via a temp file in the same folder, then rename over the target.

    The file gets the mode an ordinary `open(path, "w")` would give (0666 less the umask),
    not the 0600 of the temp file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data.encode("utf-8") if isinstance(data, str) else data)
            os.fchmod(fh.fileno(), 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_figure(fig, path: str | os.PathLike, dpi: int = 120) -> None:
    """A matplotlib figure written atomically (rendered in memory, then write_atomic) in the
    format its file name says when matplotlib knows it (x.svg, x.pdf), else png, and closed."""
    import io

    import matplotlib.pyplot as plt

    suffix = Path(path).suffix.lstrip(".").lower()
    buf = io.BytesIO()
    fig.savefig(buf, format=suffix if suffix in fig.canvas.get_supported_filetypes() else "png", dpi=dpi)
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def write_json(path: str | os.PathLike, obj: Any) -> None:
    write_atomic(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def sha256_file(path: str | os.PathLike) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def sha256_text(text: str | bytes) -> str:
    return hashlib.sha256(text.encode("utf-8") if isinstance(text, str) else text).hexdigest()


def is_inside(path: str | os.PathLike, folder: str | os.PathLike) -> bool:
    """Does `path` resolve (symlinks followed) to `folder` or somewhere below it?"""
    return Path(path).resolve().is_relative_to(Path(folder).resolve())


# -- a folder written whole, then switched in --------------------------------------------
@contextlib.contextmanager
def staging_folder(target: str | os.PathLike) -> Iterator[Path]:
    """A fresh temp folder beside `target` (same parent, so the switch is a rename); removed
    again if the block fails, so a failed write leaves nothing behind."""
    target = Path(target).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.new-{os.getpid()}-"))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one system call (Linux renameat2 RENAME_EXCHANGE); False where the
    C library or the file system cannot."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError, TypeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def switch_in(new: str | os.PathLike, target: str | os.PathLike) -> None:
    """Make the complete folder `new` the folder `target`, replacing an old one whole.

    One atomic exchange where the system has it; elsewhere the old folder is first renamed
    to `target.old-<pid>` (kept until the new one is in place), so at every moment `target`
    is either all old, absent with both complete copies beside it, or all new."""
    new, target = Path(new), Path(target)
    if not target.exists():
        os.rename(new, target)
        return
    if _exchange(new, target):
        shutil.rmtree(new)   # `new` now holds the old folder
        return
    old = target.with_name(f"{target.name}.old-{os.getpid()}")
    shutil.rmtree(old, ignore_errors=True)
    os.rename(target, old)
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(old, target)
        raise
    shutil.rmtree(old)


# -- one writer per output folder ------------------------------------------------------------
def lock_path(target: str | os.PathLike) -> Path:
    target = Path(target).resolve()
    return target.with_name(f".{target.name}.lock")


@contextlib.contextmanager
def output_lock(target: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive lock on the output folder `target` for the block, or fail at once.

    The lock is a flock on `.NAME.lock` beside the folder (beside, not inside: the folder
    itself is switched for a new one when its dataset is written). It is removed on release;
    a lock taken on a file that was meanwhile removed is taken again on the new one."""
    path = lock_path(target)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputError(target, "another toolkit process is writing this folder (it holds "
                                      f"{path.name}); wait for it to finish") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)   # the holder before us removed the file: lock the one there now
    try:
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        os.close(fd)
