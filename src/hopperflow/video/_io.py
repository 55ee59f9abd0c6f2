"""Reading and writing frame sequences (private): TIFF stacks, folders of PNG/TIFF files, video files.

Readers give random access to one frame at a time (``read(i, roi=None)``), so that memory does not
grow with the length of a video and each worker process can read its own chunk of frames.  Writers
write frame by frame under a temporary name and rename at the end (nothing half-written).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..errors import DataFileError, ParameterError

__all__ = ["open_video", "VideoSource", "VideoWriter", "IMAGE_SUFFIXES", "VIDEO_SUFFIXES"]

TIFF_SUFFIXES = (".tif", ".tiff")
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")


def _one_line(exc: BaseException, limit: int = 240) -> str:
    """An exception as one short line (decoders' messages may span lines)."""
    text = " ".join(f"{type(exc).__name__}: {exc}".split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _gray(a: np.ndarray, source: str) -> np.ndarray:
    """One channel: RGB(A) frames are averaged over their colour channels."""
    if a.ndim == 3 and a.shape[-1] in (3, 4):
        a = a[..., :3].mean(axis=-1)
    if a.ndim != 2:
        raise DataFileError(f"{source}: a frame has shape {a.shape}, expected a 2-D grey or RGB image")
    return a


class VideoSource:
    """A sequence of frames with random access.

    Use :func:`open_video`; ``len(src)`` is the number of frames, ``src.shape`` (height, width) and
    ``src.read(i, roi=(r0, r1, c0, c1))`` a frame as a float32 array (the ROI's rows r0:r1 and
    columns c0:c1 when given).  Sources are picklable (a worker process reopens the file).
    """

    kind = "?"

    def __init__(self, path: Path):
        self.path = Path(path)
        self.shape: tuple[int, int] = (0, 0)
        self.n_frames = 0
        self.dtype = np.dtype("uint8")

    def __len__(self) -> int:
        return self.n_frames

    def read(self, i: int, roi=None) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _check(self, a: np.ndarray, i: int) -> np.ndarray:
        a = _gray(np.asarray(a), f"{self.path} frame {i}")
        if a.shape != self.shape:
            raise DataFileError(f"{self.path}: frame {i} is {a.shape[1]}x{a.shape[0]} pixels, frame 0 is "
                                f"{self.shape[1]}x{self.shape[0]}: frames of differing sizes")
        return a

    @staticmethod
    def _crop(a: np.ndarray, roi) -> np.ndarray:
        if roi is None:
            return np.asarray(a, dtype=np.float32)
        r0, r1, c0, c1 = roi
        return np.asarray(a[r0:r1, c0:c1], dtype=np.float32)

    def close(self) -> None:
        pass

    def __getstate__(self):
        state = self.__dict__.copy()
        for k in list(state):
            if k.startswith("_h"):
                state[k] = None
        return state


class _TiffSource(VideoSource):
    kind = "tiff"

    def __init__(self, path: Path):
        super().__init__(path)
        import tifffile

        try:
            with tifffile.TiffFile(path) as tif:
                pages = tif.pages
                n = len(pages)
                if n == 0:
                    raise DataFileError(f"{path}: cannot be decoded as TIFF (no image in it)")
                p0 = pages.first
                # tifffile groups consecutive pages of one shape into a series: one series holding
                # every page means every frame has frame 0's size (checked from the tags, no decoding)
                series = tif.series
                in_first = len(series[0].pages) if series else n
                if len(series) > 1 or in_first != n:
                    # series also split for other reasons (metadata of separate writes): check each page
                    pages.cache = False
                    for k in range(n):
                        pk = pages[k]
                        if tuple(pk.shape[:2]) != tuple(p0.shape[:2]):
                            raise DataFileError(f"{path}: frame {k} is {pk.shape[1]}x{pk.shape[0]} pixels, frame 0 "
                                                f"is {p0.shape[1]}x{p0.shape[0]}: frames of differing sizes")
                self.n_frames = n
                self.shape = tuple(int(v) for v in p0.shape[:2])
                self.dtype = np.dtype(p0.dtype)
                self._multi_sample = p0.ndim == 3
        except DataFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - tifffile raises many kinds
            raise DataFileError(f"{path}: cannot be decoded as TIFF ({_one_line(exc)})") from None
        self._hmm = None
        self._htif = None

    def _memmap(self):
        if self._hmm is None:
            import tifffile

            try:
                mm = tifffile.memmap(self.path, mode="r")
                if mm.shape[-2:] == self.shape or (mm.ndim == 2 and self.n_frames == 1):
                    self._hmm = mm.reshape(self.n_frames, *self.shape)
                else:
                    self._hmm = False
            except Exception:  # noqa: BLE001 - not memory-mappable (compressed, tiled): read pages
                self._hmm = False
        return self._hmm

    def read(self, i: int, roi=None) -> np.ndarray:
        mm = self._memmap() if not self._multi_sample else False
        if mm is not False:
            return self._crop(mm[i], roi)
        import tifffile

        if self._htif is None:
            self._htif = tifffile.TiffFile(self.path)
        try:
            a = self._htif.pages[i].asarray()
        except Exception as exc:  # noqa: BLE001
            raise DataFileError(f"{self.path}: frame {i} cannot be decoded ({_one_line(exc)})") from None
        return self._crop(self._check(a, i), roi)

    def close(self) -> None:
        if self._htif is not None:
            self._htif.close()
            self._htif = None
        self._hmm = None


class _FolderSource(VideoSource):
    kind = "folder"

    def __init__(self, path: Path):
        super().__init__(path)
        files = sorted(p for p in Path(path).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith("."))
        if not files:
            raise DataFileError(f"{path}: a folder without PNG/TIFF/JPEG images")
        self.files = files
        self.n_frames = len(files)
        from PIL import Image

        sizes = {}
        for k, f in enumerate(files):
            try:
                with Image.open(f) as im:      # reads the header only
                    size = im.size
            except Exception as exc:  # noqa: BLE001
                raise DataFileError(f"{f}: cannot be decoded as an image ({_one_line(exc)})") from None
            if not sizes:
                sizes[size] = k
            elif size not in sizes:
                (w0, h0), = sizes
                raise DataFileError(f"{path}: frame {k} ({f.name}) is {size[0]}x{size[1]} pixels, frame 0 is "
                                    f"{w0}x{h0}: frames of differing sizes")
        a0 = self._decode(0)
        self.shape = a0.shape
        self.dtype = a0.dtype

    def _decode(self, i):
        import imageio.v3 as iio

        try:
            return _gray(np.asarray(iio.imread(self.files[i])), str(self.files[i]))
        except DataFileError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise DataFileError(f"{self.files[i]}: cannot be decoded ({_one_line(exc)})") from None

    def read(self, i: int, roi=None) -> np.ndarray:
        return self._crop(self._check(self._decode(i), i), roi)


class _ImageioSource(VideoSource):
    """A video file through imageio (needs a plugin such as imageio-ffmpeg or pyav).

    Frames are decoded in order; a read before the last one read restarts the decoder, so a worker
    reading a chunk of frames decodes (and drops) the frames before it.
    """

    kind = "video"

    def __init__(self, path: Path):
        super().__init__(path)
        import imageio.v3 as iio

        try:
            props = iio.improps(path)
            it = iio.imiter(path)
            a0 = _gray(np.asarray(next(iter(it))), str(path))
        except StopIteration:
            raise DataFileError(f"{path}: a video without frames") from None
        except Exception as exc:  # noqa: BLE001
            raise DataFileError(f"{path}: cannot be decoded as a video ({_one_line(exc)})") from None
        n = props.shape[0] if props.shape and len(props.shape) >= 3 else None
        if n is None or not np.isfinite(n) or n <= 0:          # some plugins do not know (ffmpeg: inf)
            n = sum(1 for _ in iio.imiter(path))
        self.n_frames = int(n)
        self.shape = a0.shape
        self.dtype = a0.dtype
        self._hit = None
        self._hnext = 0

    def read(self, i: int, roi=None) -> np.ndarray:
        import imageio.v3 as iio

        if self._hit is None or i < self._hnext:
            self._hit = iter(iio.imiter(self.path))
            self._hnext = 0
        try:
            while True:
                a = next(self._hit)
                self._hnext += 1
                if self._hnext - 1 == i:
                    break
        except StopIteration:
            raise DataFileError(f"{self.path}: frame {i} cannot be decoded (the video ends early)") from None
        except Exception as exc:  # noqa: BLE001
            raise DataFileError(f"{self.path}: frame {i} cannot be decoded ({_one_line(exc)})") from None
        return self._crop(self._check(a, i), roi)


def open_video(path) -> VideoSource:
    """Open a TIFF stack, a folder of PNG/TIFF/JPEG images (sorted by name) or a video file.

    Raises
    ------
    DataFileError
        Missing file, undecodable data, frames of differing sizes.

    Examples
    --------
    >>> import tempfile, pathlib, numpy as np
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with VideoWriter(d / "a.tif") as w:
    ...     for k in range(3):
    ...         w.write(np.full((4, 5), k, dtype=np.uint8))
    >>> src = open_video(d / "a.tif")
    >>> len(src), src.shape, float(src.read(2)[0, 0])
    (3, (4, 5), 2.0)
    """
    p = Path(path)
    if not p.exists():
        raise DataFileError(f"{p}: no such file or folder")
    if p.is_dir():
        return _FolderSource(p)
    suffix = p.suffix.lower()
    if suffix in TIFF_SUFFIXES:
        return _TiffSource(p)
    if suffix in IMAGE_SUFFIXES:
        raise DataFileError(f"{p}: a single image, not a sequence (give the folder that holds the frames)")
    return _ImageioSource(p)


class VideoWriter:
    """Write frames one by one to a TIFF stack (``.tif``/``.tiff``) or a folder of PNGs (any other name).

    Frames go to a temporary name beside the target, renamed on success (:meth:`close` or leaving a
    ``with`` block without an exception); on an exception the temporary file or folder is removed.
    A folder target must not exist yet, or be empty.
    """

    def __init__(self, path, *, description: str | None = None):
        self.path = Path(path)
        self.is_tiff = self.path.suffix.lower() in TIFF_SUFFIXES
        parent = self.path.parent if str(self.path.parent) else Path(".")
        if not parent.is_dir():
            raise DataFileError(f"{self.path}: output folder {parent} does not exist")
        if not self.is_tiff and self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise ParameterError(f"{self.path}: exists and is not an empty folder (PNG output is a new folder)")
        self.n = 0
        self._tmp: Path
        if self.is_tiff:
            import tifffile

            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tif.part", dir=parent)
            os.close(fd)
            self._tmp = Path(tmp)
            self._tw = tifffile.TiffWriter(self._tmp, bigtiff=True)
            self._description = description
        else:
            self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".part", dir=parent))
            self._tw = None

    def write(self, frame: np.ndarray) -> None:
        frame = np.ascontiguousarray(frame)
        if self.is_tiff:
            kw = {"description": self._description} if (self.n == 0 and self._description) else {}
            self._tw.write(frame, contiguous=True, photometric="minisblack", metadata=None, **kw)
        else:
            import imageio.v3 as iio

            iio.imwrite(self._tmp / f"frame_{self.n:07d}.png", frame)
        self.n += 1

    def close(self) -> None:
        if self.is_tiff:
            self._tw.close()
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self._tmp, 0o666 & ~umask)
            os.replace(self._tmp, self.path)
        else:
            if self.path.exists():
                self.path.rmdir()
            os.replace(self._tmp, self.path)

    def abort(self) -> None:
        if self.is_tiff:
            with contextlib.suppress(Exception):
                self._tw.close()
            with contextlib.suppress(FileNotFoundError):
                self._tmp.unlink()
        else:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False
