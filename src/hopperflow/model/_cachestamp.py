"""Stale numba caches of the simulator's kernels (private).

numba's on-disk cache checks only the source file of the function it caches. The simulator's
kernels (``_trajectory``, ``_lanes``, ``_steps``) compile the segmenter of
:mod:`hopperflow._segkernel` into themselves, so after an edit of ``_segkernel.py`` their cached
machine code would keep the old segmenter while :func:`hopperflow.segment` has the new one. This
module records a digest of ``_segkernel.py`` beside the caches and drops the dependent caches when
it changes. It must run before the kernel modules are imported.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

#: The kernel modules whose cached code embeds the segmenter.
DEPENDENTS = ("_trajectory", "_lanes", "_steps")


def drop_stale_caches(source, cache: Path, dependents=DEPENDENTS) -> bool:
    """Delete the cached numba code of ``dependents`` in ``cache`` if ``source`` (a file or a
    sequence of files) changed since the digest stamped there; returns True when it did.  (With
    ``NUMBA_CACHE_DIR`` set the caches live elsewhere: clear that folder after such an edit.)  Nothing happens where ``cache`` is not
    writable (an installed package: an upgrade replaces every file, which numba does notice).

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp()); (d / "k.py").write_text("a"); (d / "c").mkdir()
    1
    >>> drop_stale_caches(d / "k.py", d / "c"), drop_stale_caches(d / "k.py", d / "c")
    (True, False)
    """
    try:
        sources = [source] if isinstance(source, (str, Path)) else list(source)
        digest = hashlib.sha256(b"".join(Path(s).read_bytes() for s in sources)).hexdigest()
        stamp = Path(cache) / "segkernel.sha256"
        if stamp.exists() and stamp.read_text() == digest:
            return False
        for name in dependents:
            for f in Path(cache).glob(f"{name}.*.nb[ic]"):
                f.unlink(missing_ok=True)
        Path(cache).mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest)
        return True
    except OSError:
        return False
