"""Write-then-rename, so that an interrupted write never leaves a half file under the final name."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from ..errors import DataFileError


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _remove_stale(parent: Path, name: str) -> None:
    """Delete temporaries of ``name`` left by writers that were killed (their process is gone)."""
    prefix = f".{name}."
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return
    for e in entries:
        if not (e.name.startswith(prefix) and e.name.endswith(".part")):
            continue
        pid = e.name[len(prefix):].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            with contextlib.suppress(OSError):
                os.unlink(e.path)


@contextlib.contextmanager
def atomic_path(path, *, suffix: str | None = None):
    """Yield a temporary path beside ``path``; on success rename it to ``path``, else delete it.

    The temporary is ``.<name>.<pid>.<random><suffix>.part``; temporaries of the same name whose
    writer process no longer exists (a killed run) are removed when the name is written again.

    Parameters
    ----------
    path : str or os.PathLike
        The final file name.
    suffix : str, optional
        Suffix of the temporary name (some writers choose the format by suffix); default the
        final name's suffix.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "a.txt") as tmp:
    ...     _ = tmp.write_text("hello")
    >>> (d / "a.txt").read_text()
    'hello'
    """
    final = Path(path)
    parent = final.parent if str(final.parent) else Path(".")
    if not parent.is_dir():
        raise DataFileError(f"{final}: output folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise DataFileError(f"{final}: output folder {parent} is not writable")
    _remove_stale(parent, final.name)
    try:
        # the writer's process id in the name: a later write can tell a killed writer's leftover
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.{os.getpid()}.",
                                   suffix=(final.suffix if suffix is None else suffix) + ".part", dir=parent)
    except OSError as exc:
        raise DataFileError(f"{final}: cannot write in {parent} ({exc.strerror or exc})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes the file private (0600); give it the permissions a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        os.replace(tmp_path, final)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise
