"""``hopperflow track``: a video -> the tracks table the pipeline reads (mm, a diameter per row).

Stages (see ``docs/video.md``):

1. **Locate** (:mod:`hopperflow.video.locate`) in a region of interest around the outlet, chunk by
   chunk of frames, in worker processes; each finished chunk's features are written atomically to
   a parts folder beside the output, so a killed run resumes at the next chunk.
2. **Classify**: a Gaussian mixture over the apparent diameters, fitted on the video itself
   (:class:`hopperflow.video.classify.SizeClassifier`), gives every feature class probabilities.
3. **Link** with trackpy (``NearestVelocityPredict``: the search starts from where the grain's last
   velocity takes it, so grains that accelerate through the outlet stay linked; an adaptive search
   range in dense networks; ``memory`` frames of gaps), streamed frame by frame.
4. **One class per track**: the class probabilities of a track's frames (clipped, so one odd frame
   cannot decide) are summed and the best class is given to every row of the track.

Output: ``frame, particle, x, y, diameter`` in mm (image coordinates: ``x = column *
pixel_scale``, ``y = row * pixel_scale``, y down) plus ``confidence`` (the track's class posterior),
``size`` (the feature's apparent diameter, mm), ``brightness``, ``gap`` (frames bridged before
this row: rows linked across gaps have gap > 0) and ``edge`` (the feature touches the region's
border).
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from .._validate import real
from ..errors import HopperflowError, ParameterError
from ._io import VideoSource, open_video
from .classify import SizeClassifier
from .locate import LocateSettings, flat_field, locate_frame

__all__ = ["track_video", "TrackResult", "roi_around_outlet", "parts_dir"]

log = logging.getLogger(__name__)

#: least log-probability one frame can give a class when a track's frames vote
VOTE_FLOOR = -5.0
PARTS_FORMAT = "hopperflow-track-parts/1"


@dataclass
class TrackResult:
    """What :func:`track_video` wrote and measured."""

    path: Path
    n_frames: int
    n_rows: int
    n_tracks: int
    roi: tuple[int, int, int, int]
    classes: dict
    counters: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    resumed_chunks: int = 0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["path"] = str(self.path)
        return d


def roi_around_outlet(shape, pixel_scale: float, outlet_center, outlet_width: float, *, margin: float,
                      below: float | None = None):
    """Region of interest (row0, row1, col0, col1), pixels, around an outlet given in image mm.

    The semicircle of radius D/2 above the outlet (image y down) widened by ``margin`` mm on every
    side, and ``below`` mm (default ``margin``) below the outlet line; clipped to the frame.

    Examples
    --------
    >>> roi_around_outlet((925, 1291), 0.2, (129.0, 172.0), 33.2, margin=25.8)
    (647, 925, 433, 858)
    """
    s = real("pixel_scale", pixel_scale, positive=True)
    xc, yc = (float(v) for v in outlet_center)
    r = real("outlet_width", outlet_width, positive=True) / 2
    below = margin if below is None else below
    r0 = int(math.floor((yc - r - margin) / s))
    r1 = int(math.ceil((yc + below) / s)) + 1
    c0 = int(math.floor((xc - r - margin) / s))
    c1 = int(math.ceil((xc + r + margin) / s)) + 1
    return _clip_roi((r0, r1, c0, c1), shape)


def _clip_roi(roi, shape):
    r0, r1, c0, c1 = (int(v) for v in roi)
    h, w = shape
    out = (max(0, r0), min(h, r1), max(0, c0), min(w, c1))
    if out[1] - out[0] < 2 or out[3] - out[2] < 2:
        raise ParameterError(f"the region of interest (rows {r0}:{r1}, columns {c0}:{c1}) has no pixel inside the "
                             f"{w}x{h} frame: check --roi / --outlet-center (mm, image coordinates) and --pixel-scale")
    return out


def parts_dir(out) -> Path:
    """The folder of finished chunks beside an output ``OUT``: ``.OUT.parts``."""
    out = Path(out)
    return out.with_name(f".{out.name}.parts")


def _locate_chunk(src: VideoSource, a: int, b: int, roi, settings: LocateSettings, gain=None) -> pd.DataFrame:
    parts = []
    for i in range(a, b):
        img = src.read(i, roi)
        parts.append(locate_frame(img, settings, frame=i, offset=(roi[0], roi[2]), gain=gain))
    src.close()
    parts = [p for p in parts if len(p)]
    if not parts:
        return locate_frame(np.zeros((4, 4)), settings)
    return pd.concat(parts, ignore_index=True)


def _write_parquet_atomic(df: pd.DataFrame, path: Path) -> None:
    from ..io._atomic import atomic_path

    with atomic_path(path) as tmp:
        df.to_parquet(tmp, index=False)


def _video_identity(path: Path) -> dict:
    p = Path(path)
    st = p.stat()
    ident = {"path": str(p.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
    if p.is_dir():
        ident["files"] = sum(1 for _ in p.iterdir())
    return ident


def track_video(video, out, *, pixel_scale: float, diameters=(6.0, 7.4, 8.6), fps: float = 130.0,
                roi=None, outlet_center=None, outlet_width: float | None = None, margin: float | None = None,
                below: float | None = None, frames: tuple[int, int] | None = None,
                search_range: float | None = None, memory: int = 3, processes: int | None = None,
                chunk_frames: int | None = None, smoothing: float = 1.0, threshold: float | None = None,
                flatten: bool = True, progress: bool = False, keep_parts: bool = False) -> TrackResult:
    """Track a video of disks into a tracks table (Parquet or CSV) in mm with a diameter per row.

    Parameters
    ----------
    video : str or os.PathLike
        TIFF stack, folder of PNG/TIFF frames, or a video file imageio can read.
    out : str or os.PathLike
        Output tracks file (``.parquet`` or ``.csv``), written atomically.
    pixel_scale : float
        mm per pixel.
    diameters : sequence of float
        The grain classes' diameters, mm.
    fps : float
        Frame rate (recorded in the result; the pipeline needs it as ``--fps``).
    roi : (x0, y0, x1, y1), optional
        Region of interest in image mm (x right, y down from the top-left pixel's centre).
    outlet_center, outlet_width : optional
        The outlet (image mm) and its width (mm): the region of interest is the semicircle above it
        widened by ``margin`` (default 3 d_max) and ``below`` mm below the line.  Without ``roi``
        and outlet, the whole frame is tracked.
    frames : (int, int), optional
        Frames [a, b) only.
    search_range : float, optional
        Largest distance (mm) a grain may move from its predicted position between frames
        (default 0.8 of the smallest diameter: a search range of 0.45 d_S lost grains whose velocity
        changed by more than that in a frame, in collisions near the outlet at 2x the virtual hopper's
        speed).
    memory : int
        Frames a grain may be missed and still keep its id.
    processes : int, optional
        Worker processes for locating (default: the CPUs available, at most 8; 1: no workers).
    chunk_frames : int, optional
        Frames per chunk (the unit of work and of resumption); default a sixteenth of the frames,
        between 10 and 200.
    smoothing, threshold
        Locating settings (see :class:`hopperflow.video.locate.LocateSettings`).
    flatten : bool
        Divide every frame by the lighting estimated from the sample frames
        (:func:`hopperflow.video.locate.flat_field`), so that dim disks in a dark corner are found
        and sized like the others.
    progress : bool
        Progress bars.
    keep_parts : bool
        Keep the parts folder of located features after success.

    Raises
    ------
    DataFileError
        A video that cannot be decoded, frames of differing sizes.
    ParameterError
        An empty region of interest; a pixel scale with which no grain matches a diameter; bad
        options.  Nothing is written under ``out`` on error.
    """
    t_start = time.perf_counter()
    out = Path(out)
    if out.suffix.lower() not in (".parquet", ".csv"):
        raise ParameterError(f"{out}: the tracks output must end in .parquet or .csv")
    s = real("pixel_scale", pixel_scale, positive=True)
    fps = real("fps", fps, positive=True)
    d = sorted(real("diameters", v, positive=True) for v in diameters)
    if not d:
        raise ParameterError("parameter 'diameters' needs at least one diameter")
    if int(memory) != memory or memory < 0:
        raise ParameterError(f"parameter 'memory' must be a non-negative integer, got {memory!r}")
    chunk_frames = 0 if chunk_frames is None else chunk_frames        # 0: chosen below from the frames
    if chunk_frames != 0 and (int(chunk_frames) != chunk_frames or chunk_frames < 1):
        raise ParameterError(f"parameter 'chunk_frames' must be a positive integer, got {chunk_frames!r}")
    search_range = 0.8 * d[0] if search_range is None else real("search_range", search_range, positive=True)
    src = open_video(video)
    n_all = len(src)
    a, b = (0, n_all) if frames is None else (max(0, int(frames[0])), min(n_all, int(frames[1])))
    if b <= a:
        raise ParameterError(f"parameter 'frames' selects no frame of the {n_all} in {video}")
    if chunk_frames == 0:
        chunk_frames = max(10, min(200, math.ceil((b - a) / 16)))
    margin = 3.0 * d[-1] if margin is None else real("margin", margin)
    if roi is not None:
        x0, y0, x1, y1 = (float(v) for v in roi)
        roi_px = _clip_roi((math.floor(min(y0, y1) / s), math.ceil(max(y0, y1) / s) + 1,
                            math.floor(min(x0, x1) / s), math.ceil(max(x0, x1) / s) + 1), src.shape)
    elif outlet_center is not None:
        if outlet_width is None:
            raise ParameterError("--outlet-center needs --outlet-width")
        roi_px = roi_around_outlet(src.shape, s, outlet_center, outlet_width, margin=margin, below=below)
    else:
        roi_px = (0, src.shape[0], 0, src.shape[1])
    settings = LocateSettings(min_radius_px=d[0] / (2 * s), max_radius_px=d[-1] / (2 * s), smoothing=smoothing,
                              threshold=threshold)
    # calibration sample before anything is written: a wrong pixel scale or an empty region fails here
    probe = np.unique(np.linspace(a, b - 1, num=min(12, b - a)).round().astype(int))
    probe_frames = [src.read(int(i), roi_px) for i in probe]
    gain = flat_field(probe_frames, settings) if flatten else None      # the lighting, from the same frames
    sample = pd.concat([locate_frame(img, settings, frame=int(i), offset=(roi_px[0], roi_px[2]), gain=gain)
                        for i, img in zip(probe, probe_frames)], ignore_index=True)
    inner = sample[~sample["edge"]] if (~sample["edge"]).any() else sample
    if len(inner) == 0:
        raise ParameterError(f"{video}: no grain found in the region of interest (rows {roi_px[0]}:{roi_px[1]}, "
                             f"columns {roi_px[2]}:{roi_px[3]}) of {len(probe)} sample frames")
    SizeClassifier.fit(inner["size"].to_numpy() * s, diameters=d)     # raises on a wrong pixel scale
    t_probe = time.perf_counter()

    # stage 1: locate, chunk by chunk, resumable
    pdir = parts_dir(out)
    ident = {"format": PARTS_FORMAT, "video": _video_identity(Path(video)), "n_frames": n_all, "shape": list(src.shape),
             "frames": [a, b], "roi": list(roi_px), "settings": asdict(settings), "chunk_frames": int(chunk_frames),
             "flatten": bool(flatten)}
    created = False
    if pdir.exists():
        try:
            old = json.loads((pdir / "settings.json").read_text())
        except (OSError, ValueError):
            raise ParameterError(f"{pdir}: a parts folder that is not a hopperflow track run; remove it") from None
        if old != json.loads(json.dumps(ident)):
            raise ParameterError(f"{pdir}: holds a run of another video or other settings; remove it or choose "
                                 "another --out")
    else:
        pdir.mkdir(parents=True)
        created = True
        from ..io._atomic import atomic_path

        with atomic_path(pdir / "settings.json") as tmp:
            tmp.write_text(json.dumps(ident, indent=1))
    chunks = [(c, min(c + chunk_frames, b)) for c in range(a, b, chunk_frames)]
    name = lambda c: pdir / f"features_{c:010d}.parquet"  # noqa: E731
    todo = [(c, e) for c, e in chunks if not name(c).exists()]
    resumed = len(chunks) - len(todo)
    n_proc = _processes(processes)
    # stages 1 and 3 together: workers locate chunks, this process links them in order as they come
    linker = _StreamLinker(s, search_range, memory, pdir)
    try:
        _run_chunks(src, chunks, todo, roi_px, settings, n_proc, name, progress, linker, gain)
    except HopperflowError:
        # bad input (a frame that cannot be decoded): nothing of this run is kept
        if created:
            shutil.rmtree(pdir, ignore_errors=True)
        raise
    except BaseException:
        # interrupted: finished chunks stay for the next run
        if created and not any(pdir.glob("features_*.parquet")):
            shutil.rmtree(pdir, ignore_errors=True)
        raise
    t_locate = time.perf_counter()

    # stage 2: classes from the video's own features
    sizes = []
    for c, _ in chunks:
        f = pd.read_parquet(name(c), columns=["size", "edge"])
        sizes.append(f.loc[~f["edge"], "size"].to_numpy() * s)
    sz = np.concatenate(sizes) if sizes else np.zeros(0)
    if len(sz) > 200_000:
        sz = np.random.default_rng(0).choice(sz, 200_000, replace=False)
    clf = SizeClassifier.fit(sz, diameters=d)
    t_class = time.perf_counter()

    # stage 4: one class per track, written atomically
    n_rows, n_tracks, counters = _classify_and_write(linker.files, clf, out, memory)
    t_link = time.perf_counter()
    if not keep_parts:
        shutil.rmtree(pdir, ignore_errors=True)
    timings = {"probe_s": t_probe - t_start, "locate_link_s": t_locate - t_probe, "link_cpu_s": linker.cpu_s,
               "classify_s": t_class - t_locate, "write_s": t_link - t_class, "total_s": t_link - t_start,
               "processes": n_proc, "fps": (b - a) / max(t_link - t_start, 1e-9)}
    return TrackResult(path=out, n_frames=b - a, n_rows=n_rows, n_tracks=n_tracks, roi=tuple(roi_px),
                       classes=clf.to_dict(), counters=counters, timings=timings, resumed_chunks=resumed)


def _processes(processes):
    if processes is None:
        try:
            n = len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not Linux
            n = os.cpu_count() or 1
        return max(1, min(8, n))
    if int(processes) != processes or processes < 1:
        raise ParameterError(f"parameter 'processes' must be a positive integer, got {processes!r}")
    return int(processes)


def _bar(on, total, desc):
    from .render import _progress

    return _progress(on, total, desc)


def _run_chunks(src, chunks, todo, roi_px, settings, n_proc, name, progress, linker, gain):
    """Locate the chunks in ``todo`` (in workers when there are several), link all chunks in order."""
    total = sum(e - c for c, e in chunks)
    nxt = 0

    def feed(bar):
        nonlocal nxt
        while nxt < len(chunks) and name(chunks[nxt][0]).exists():
            c, e = chunks[nxt]
            linker.feed(pd.read_parquet(name(c)), c, e)
            bar.update(e - c)
            nxt += 1

    with _bar(progress, total, "track") as bar:
        feed(bar)
        if n_proc == 1 or len(todo) <= 1:
            for c, e in todo:
                _write_parquet_atomic(_locate_chunk(src, c, e, roi_px, settings, gain), name(c))
                feed(bar)
            return
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, wait

        # fork where there is one (no __main__ guard needed in a caller's script), spawn elsewhere
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ProcessPoolExecutor(max_workers=n_proc, mp_context=ctx) as pool:
            pending = {}
            it = iter(todo)
            for c, e in it:
                pending[pool.submit(_locate_chunk, src, c, e, roi_px, settings, gain)] = (c, e)
                if len(pending) >= 2 * n_proc:
                    break
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    c, e = pending.pop(fut)
                    _write_parquet_atomic(fut.result(), name(c))
                    nxt_chunk = next(it, None)
                    if nxt_chunk is not None:
                        pending[pool.submit(_locate_chunk, src, nxt_chunk[0], nxt_chunk[1], roi_px, settings, gain)] = nxt_chunk
                feed(bar)
        feed(bar)


class _VelocityPredictor:
    """Each track's own last velocity (trackpy's predictor interface): a grain is looked for where its
    velocity takes it, so grains that accelerate through the outlet stay linked.  A track without a
    velocity yet (new, or just re-found) borrows the velocity of the nearest track that has one: grains
    in a dense flow move with their neighbours."""

    def __init__(self):
        self.pos: dict = {}
        self.t: dict = {}
        self.v: dict = {}

    def __call__(self, t1, particles):
        from scipy.spatial import cKDTree

        pos = np.array([p.pos for p in particles], dtype=float).reshape(len(particles), -1)
        dt = np.array([t1 - p.t for p in particles], dtype=float)
        vel = [self.v.get(p.track.id) for p in particles]
        known = np.array([v is not None for v in vel], dtype=bool)
        v = np.zeros_like(pos)
        if known.any():
            v[known] = np.array([vel[i] for i in np.flatnonzero(known)])
            if not known.all():
                _, j = cKDTree(pos[known]).query(pos[~known])
                v[~known] = v[known][np.atleast_1d(j)]
        return list(pos + v * dt[:, None])

    def observe(self, t, ids, coords) -> None:
        pos, tt, vel = self.pos, self.t, self.v
        for i, c in zip(ids, coords):
            lt = tt.get(i)
            if lt is not None:
                vel[i] = (c - pos[i]) / (t - lt)
            pos[i] = c
            tt[i] = t

    def forget_before(self, t) -> None:
        """Drop tracks last seen before frame t (they cannot be linked any more)."""
        old = [i for i, lt in self.t.items() if lt < t]
        for i in old:
            self.t.pop(i, None)
            self.pos.pop(i, None)
            self.v.pop(i, None)


class _StreamLinker:
    """trackpy's linker (``link_iter``) fed chunk by chunk, frame by frame; linked chunks go to files."""

    def __init__(self, s, search_range, memory, pdir):
        import collections

        import trackpy as tp

        tp.quiet()
        self.s = s
        self.pdir = pdir
        self.pred = _VelocityPredictor()
        self.queue = collections.deque()
        self._tp = tp
        self._gen = None
        self.search_range = search_range
        self.memory = memory
        self.files: list[Path] = []
        self.cpu_s = 0.0

    def _frames(self):
        while self.queue:
            yield self.queue.popleft()

    def feed(self, f: pd.DataFrame, c: int, e: int) -> None:
        t0 = time.process_time()
        f = f.sort_values("frame", kind="stable").reset_index(drop=True)
        f["x"] = f["x"] * self.s
        f["y"] = f["y"] * self.s
        f["size"] = f["size"] * self.s
        fr = f["frame"].to_numpy()
        xy = f[["x", "y"]].to_numpy()
        pid = np.full(len(f), -1, dtype=np.int64)
        bounds = np.searchsorted(fr, np.arange(c, e + 1))
        for k in range(e - c):
            lo, hi = bounds[k], bounds[k + 1]
            if hi == lo:
                continue
            self.queue.append((c + k, xy[lo:hi]))
            if self._gen is None:
                self._gen = self._tp.link_iter(self._frames(), self.search_range, memory=self.memory,
                                               predictor=self.pred, adaptive_stop=0.1 * self.search_range,
                                               adaptive_step=0.9)
            t, labels = next(self._gen)
            labels = np.asarray(labels, dtype=np.int64)
            self.pred.observe(t, labels, xy[lo:hi])
            pid[lo:hi] = labels
        self.pred.forget_before(e - self.memory - 2)
        f["particle"] = pid
        f = f.drop(columns=[col for col in ("dt_radius", "area") if col in f.columns])
        p = self.pdir / f"linked_{c:010d}.parquet"
        _write_parquet_atomic(f, p)
        self.files.append(p)
        self.cpu_s += time.process_time() - t0


def _classify_and_write(files, clf, out, memory):
    """Give each track the class its frames vote for and write the tracks file atomically."""
    k = len(clf.diameters)
    vote_parts = []
    for p in files:
        f = pd.read_parquet(p, columns=["particle", "size", "edge"])
        lp = np.maximum(clf.log_proba(f["size"].to_numpy()), VOTE_FLOOR) if len(f) else np.zeros((0, k))
        edge = f["edge"].to_numpy()
        # a disk cut by the region's border looks smaller: it votes only in tracks that have no other frame
        cols = np.hstack([lp * ~edge[:, None], lp * edge[:, None], (~edge)[:, None]])
        vote_parts.append(pd.DataFrame(cols).groupby(f["particle"].to_numpy()).sum())
    V = pd.concat(vote_parts).groupby(level=0).sum() if vote_parts else pd.DataFrame(np.zeros((0, 2 * k + 1)))
    pids = V.index.to_numpy()
    Va = V.to_numpy(dtype=float)
    Vm = np.where(Va[:, 2 * k:] > 0, Va[:, :k], Va[:, k:2 * k]) if len(pids) else np.zeros((0, k))
    cls = Vm.argmax(axis=1) if len(pids) else np.zeros(0, dtype=int)
    post = np.exp(Vm - Vm.max(axis=1, keepdims=True)) if len(pids) else Vm
    conf = (post[np.arange(len(pids)), cls] / post.sum(axis=1)) if len(pids) else np.zeros(0)
    lut_d = pd.Series(np.asarray(clf.diameters)[cls], index=pids)
    lut_c = pd.Series(conf, index=pids)
    last = pd.Series(dtype="float64")
    n_gap_rows = n_gap_frames = n_rows = 0
    cols = ["frame", "particle", "x", "y", "diameter", "confidence", "size", "brightness", "gap", "edge"]
    from ..io._atomic import atomic_path

    with atomic_path(out) as tmp:
        writer = None
        header = True
        try:
            for p in files:
                df = pd.read_parquet(p)
                df = df.sort_values(["particle", "frame"], kind="stable")
                pa_ = df["particle"].to_numpy()
                prev = np.r_[-1, df["frame"].to_numpy()[:-1]].astype(np.int64)
                first = np.r_[True, pa_[1:] != pa_[:-1]] if len(pa_) else np.zeros(0, dtype=bool)
                carried = last.reindex(pa_[first]).to_numpy()
                prev[first] = np.where(np.isnan(carried), -1, carried).astype(np.int64)
                gap = np.where(prev >= 0, df["frame"].to_numpy() - prev - 1, 0)
                df["gap"] = gap
                n_gap_rows += int((gap > 0).sum())
                n_gap_frames += int(gap.sum())
                lastf = df.groupby("particle")["frame"].max().astype("float64")
                last = pd.concat([last[~last.index.isin(lastf.index)], lastf])
                df = df.sort_values(["frame", "particle"], kind="stable")
                df["diameter"] = lut_d.loc[df["particle"].to_numpy()].to_numpy()
                df["confidence"] = lut_c.loc[df["particle"].to_numpy()].to_numpy()
                df = df[cols].astype({"frame": "int64", "particle": "int64", "gap": "int64"})
                n_rows += len(df)
                if out.suffix.lower() == ".csv":
                    df.to_csv(tmp, mode="w" if header else "a", header=header, index=False)
                    header = False
                else:
                    import pyarrow as pa
                    import pyarrow.parquet as pq

                    t = pa.Table.from_pandas(df, preserve_index=False)
                    if writer is None:
                        writer = pq.ParquetWriter(tmp, t.schema)
                    writer.write_table(t)
            if n_rows == 0:
                raise ParameterError(f"{out}: no grain was tracked in the region of interest")
        finally:
            if writer is not None:
                writer.close()
    counters = {"rows_linked_across_gaps": n_gap_rows, "frames_bridged": n_gap_frames,
                "tracks": int(len(pids)), "tracks_per_class": {f"{dd:g}": int((cls == j).sum()) for j, dd in
                                                             enumerate(clf.diameters)},
                "tracks_low_confidence": int((conf < 0.9).sum())}
    return n_rows, int(len(pids)), counters
