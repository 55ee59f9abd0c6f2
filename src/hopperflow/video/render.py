"""The virtual camera: grains of a track table drawn as the laboratory's camera sees them.

A test bench, not a renderer: lit disks with darker rims on a dark background, a smooth gain field
(uneven lighting), an optical blur, motion blur by averaging sub-frame positions over the exposure,
shot noise and Gaussian read noise, 8-bit output.  The image model is documented in
``docs/video.md``; every parameter is a field of :class:`ImageModel`.

Coordinates: the track table is in mm in its own frame (the virtual hopper's: y up, origin on the
outlet line).  :class:`Camera` maps it to pixels; pixel (row i, column j) has its centre at image
coordinates ``x = j * pixel_scale``, ``y = i * pixel_scale`` (mm, y down from the top-left pixel), the
coordinates that ``hopperflow track`` writes.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numba as nb
import numpy as np
import pandas as pd

from .._validate import real
from ..errors import DataFileError, ParameterError

__all__ = ["Camera", "ImageModel", "render_frames", "render_run", "true_positions", "RenderResult",
           "recording_frames"]


@dataclass(frozen=True)
class Camera:
    """Where the camera looks: pixel size and the track coordinates of the top-left pixel's centre.

    Parameters
    ----------
    pixel_scale : float
        mm per pixel.
    x_left, y_top : float
        Track coordinates (mm) of the centre of pixel (row 0, column 0).
    width, height : int
        Image size in pixels.
    y_up : bool
        True when the track table's y grows upwards (the virtual hopper), False for image
        coordinates (y down).

    Examples
    --------
    >>> cam = Camera.from_field(0.0, -10.0, 100.0, 50.0, pixel_scale=0.5)
    >>> cam.width, cam.height
    (201, 121)
    >>> cam.to_pixels(50.0, 0.0)
    (100.0, 100.0)
    >>> cam.to_image_mm(50.0, 0.0)
    (50.0, 50.0)
    """

    pixel_scale: float
    x_left: float
    y_top: float
    width: int
    height: int
    y_up: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "pixel_scale", real("pixel_scale", self.pixel_scale, positive=True))
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ParameterError(f"parameter '{name}' must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))

    @classmethod
    def from_field(cls, xmin: float, ymin: float, xmax: float, ymax: float, *, pixel_scale: float,
                   y_up: bool = True) -> "Camera":
        """The camera that covers the box [xmin, xmax] x [ymin, ymax] (track coordinates, mm)."""
        s = real("pixel_scale", pixel_scale, positive=True)
        if not (xmax > xmin and ymax > ymin):
            raise ParameterError(f"the field of view [{xmin}, {xmax}] x [{ymin}, {ymax}] mm is empty")
        w = int(math.floor((xmax - xmin) / s + 1e-9)) + 1
        h = int(math.floor((ymax - ymin) / s + 1e-9)) + 1
        return cls(pixel_scale=s, x_left=float(xmin), y_top=float(ymax if y_up else ymin), width=w, height=h,
                   y_up=bool(y_up))

    def to_pixels(self, x, y):
        """(column, row) of track coordinates (mm)."""
        col = (np.asarray(x, dtype=float) - self.x_left) / self.pixel_scale
        dy = (self.y_top - np.asarray(y, dtype=float)) if self.y_up else (np.asarray(y, dtype=float) - self.y_top)
        row = dy / self.pixel_scale
        if np.ndim(col) == 0:
            return float(col), float(row)
        return col, row

    def to_image_mm(self, x, y):
        """Image coordinates (mm, y down from the top-left pixel's centre) of track coordinates."""
        col, row = self.to_pixels(x, y)
        if np.ndim(col) == 0:
            return col * self.pixel_scale, row * self.pixel_scale
        return col * self.pixel_scale, row * self.pixel_scale

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ImageModel:
    """The image model of the virtual camera (intensities as fractions of the sensor's full scale).

    Parameters
    ----------
    background : float
        Level of the dark background.
    brightness : float
        Level of a disk's lit body (before the gain field).
    brightness_spread : float
        Relative standard deviation of the body level from grain to grain (fixed per grain).
    rim_width : float
        Width of the darker rim, as a fraction of the grain's radius.
    rim_depth : float
        Darkening at the very edge, as a fraction of the body level (smooth from 0 at the inner
        edge of the rim).
    vignette, gradient : float
        Gain field G = (1 + gradient u)(1 - vignette (u^2 + v^2) / 2), u, v in [-1, 1] across the
        image: a vignette and a left-right gradient of the lighting.
    psf_sigma : float
        Optical blur, standard deviation of a Gaussian point spread function (pixels).
    exposure : float
        Exposure time as a fraction of the frame interval (0: instantaneous).  Each frame averages
        the grains drawn at sub-frame times spread evenly over the exposure, centred on the frame
        time, positions interpolated linearly between the track's frames.
    read_noise : float
        Standard deviation of the Gaussian read noise.
    full_well : float
        Photo-electrons at full scale; shot noise is Poisson in these (0: no shot noise).
    max_subsamples : int
        Most sub-frame positions per frame (enough for at most half a pixel between them otherwise).

    Examples
    --------
    >>> ImageModel().exposure
    0.5
    >>> ImageModel.preset("hard").read_noise
    0.06
    """

    background: float = 0.08
    brightness: float = 0.80
    brightness_spread: float = 0.04
    rim_width: float = 0.18
    rim_depth: float = 0.55
    vignette: float = 0.25
    gradient: float = 0.15
    psf_sigma: float = 0.7
    exposure: float = 0.5
    read_noise: float = 0.02
    full_well: float = 1000.0
    max_subsamples: int = 32

    def __post_init__(self) -> None:
        for name in ("background", "brightness", "rim_width", "rim_depth", "exposure", "read_noise",
                     "brightness_spread", "vignette", "psf_sigma", "full_well"):
            v = real(name, getattr(self, name))
            if v < 0:
                raise ParameterError(f"parameter '{name}' must be >= 0, got {v!r}")
        if not self.brightness > self.background:
            raise ParameterError(f"parameter 'brightness' ({self.brightness}) must exceed 'background' ({self.background})")
        if self.rim_width > 1 or self.rim_depth > 1 or self.vignette >= 1 or abs(self.gradient) >= 1:
            raise ParameterError("parameters 'rim_width', 'rim_depth' must be <= 1, 'vignette' and |gradient| < 1")
        if self.exposure > 1:
            raise ParameterError(f"parameter 'exposure' is a fraction of the frame interval, <= 1, got {self.exposure}")
        if int(self.max_subsamples) != self.max_subsamples or self.max_subsamples < 1:
            raise ParameterError(f"parameter 'max_subsamples' must be a positive integer, got {self.max_subsamples!r}")

    @classmethod
    def preset(cls, name: str) -> "ImageModel":
        """``'clean'`` (no noise, no blur), ``'mild'`` (the default) or ``'hard'`` (3x the noise, a full-frame
        exposure, stronger uneven lighting, a wider optical blur)."""
        presets = {
            "clean": dict(read_noise=0.0, full_well=0.0, exposure=0.0, vignette=0.0, gradient=0.0),
            "mild": {},
            "hard": dict(read_noise=0.06, full_well=300.0, exposure=1.0, vignette=0.4, gradient=0.25, psf_sigma=1.2),
        }
        if name not in presets:
            raise ParameterError(f"unknown image preset {name!r}; known: {', '.join(presets)}")
        return cls(**presets[name])

    def replace(self, **kw) -> "ImageModel":
        d = asdict(self)
        d.update({k: v for k, v in kw.items() if v is not None})
        return ImageModel(**d)


@nb.njit(cache=True, nogil=True)
def _draw(acc, cols, rows, radii, levels, bg, rim_w, rim_depth):  # pragma: no cover - numba
    """Max-composite anti-aliased disks with darker rims into ``acc`` (level above background)."""
    h, w = acc.shape
    for k in range(cols.shape[0]):
        x = cols[k]
        y = rows[k]
        r = radii[k]
        lev = levels[k] - bg
        rw = rim_w * r
        i0 = max(0, int(math.floor(y - r - 1.0)))
        i1 = min(h - 1, int(math.ceil(y + r + 1.0)))
        j0 = max(0, int(math.floor(x - r - 1.0)))
        j1 = min(w - 1, int(math.ceil(x + r + 1.0)))
        for i in range(i0, i1 + 1):
            dy = i - y
            for j in range(j0, j1 + 1):
                dx = j - x
                d = math.sqrt(dx * dx + dy * dy)
                c = r - d + 0.5
                if c <= 0.0:
                    continue
                if c > 1.0:
                    c = 1.0
                v = lev
                if rw > 0.0:
                    t = (d - (r - rw)) / rw
                    if t > 0.0:
                        if t > 1.0:
                            t = 1.0
                        v = lev - (lev + bg) * rim_depth * t * t * (3.0 - 2.0 * t)
                v *= c
                if v > acc[i, j]:
                    acc[i, j] = v


def recording_frames(tracks: pd.DataFrame) -> pd.DataFrame:
    """Number the frames of a multi-flow table as one recording: flow after flow (``vframe``).

    Each flow's frames follow the previous flow's last frame; a table without ``flow_id`` keeps its
    frame numbers.  Returns a copy with a ``vframe`` column and the offsets as ``attrs['flows']``
    (``flow_id, vframe_first, n_frames``).
    """
    df = tracks.copy()
    if "flow_id" not in df.columns:
        df["vframe"] = df["frame"].astype(np.int64)
        df.attrs["flows"] = []
        return df
    flows = []
    offset = 0
    ext = df.groupby("flow_id")["frame"].agg(["min", "max"]).sort_index()
    off = {}
    for fid, (lo, hi) in ext.iterrows():
        off[fid] = offset - int(lo)
        flows.append({"flow_id": int(fid), "vframe_first": offset, "n_frames": int(hi - lo + 1)})
        offset += int(hi - lo + 1)
    df["vframe"] = (df["frame"].to_numpy(np.int64) + df["flow_id"].map(off).to_numpy(np.int64))
    df.attrs["flows"] = flows
    return df


def _level_factor(pid: np.ndarray) -> np.ndarray:
    """A fixed pseudo-random number with unit variance per particle id (a grain keeps its brightness)."""
    h = (pid.astype(np.uint64) * np.uint64(2654435761) + np.uint64(40503)) % np.uint64(2 ** 32)
    u = h.astype(np.float64) / 2.0 ** 32
    return (u - 0.5) * math.sqrt(12.0)


class _Scene:
    """The track table as sorted arrays in pixels, with positions at any (fractional) source frame."""

    def __init__(self, tracks: pd.DataFrame, camera: Camera, model: ImageModel):
        need = {"frame", "particle", "x", "y", "diameter"}
        missing = need - set(tracks.columns)
        if missing:
            raise DataFileError(f"tracks: missing column(s) {', '.join(sorted(missing))}")
        df = recording_frames(tracks) if "vframe" not in tracks.columns else tracks
        self.flows = df.attrs.get("flows", [])
        pid = pd.factorize(df["particle"])[0] if df["particle"].dtype == object else df["particle"].to_numpy()
        f = df["vframe"].to_numpy(np.int64)
        order = np.lexsort((pid, f))
        self.f = f[order]
        self.p = np.asarray(pid)[order].astype(np.int64)
        col, row = camera.to_pixels(df["x"].to_numpy(float)[order], df["y"].to_numpy(float)[order])
        self.col = np.asarray(col, dtype=np.float64)
        self.row = np.asarray(row, dtype=np.float64)
        self.rad = df["diameter"].to_numpy(float)[order] / (2.0 * camera.pixel_scale)
        self.level = model.brightness * (1.0 + model.brightness_spread * _level_factor(self.p))
        self.f_first = int(self.f[0]) if len(self.f) else 0
        self.f_last = int(self.f[-1]) if len(self.f) else -1
        self._starts = {}
        if len(self.f):
            u, s = np.unique(self.f, return_index=True)
            e = np.r_[s[1:], len(self.f)]
            self._starts = {int(a): (int(b), int(c)) for a, b, c in zip(u, s, e)}

    def rows_of(self, frame: int) -> slice:
        s, e = self._starts.get(int(frame), (0, 0))
        return slice(s, e)

    def at(self, tau: float):
        """Positions (col, row), radii, levels and particle ids at fractional source frame ``tau``."""
        f0 = int(math.floor(tau))
        a = tau - f0
        s0, s1 = self.rows_of(f0), self.rows_of(f0 + 1)
        if a == 0.0 or s1.stop == s1.start:
            return self.col[s0], self.row[s0], self.rad[s0], self.level[s0], self.p[s0]
        p0, p1 = self.p[s0], self.p[s1]
        idx = np.searchsorted(p1, p0)
        idx_c = np.minimum(idx, max(len(p1) - 1, 0))
        m0 = (idx < len(p1)) & (p1[idx_c] == p0)
        j = idx_c[m0]
        c0, r0 = self.col[s0], self.row[s0]
        c1, r1 = self.col[s1], self.row[s1]
        keep0 = m0 if a >= 0.5 else np.ones(len(p0), dtype=bool)
        c = np.where(m0, c0 + a * (c1[idx_c] - c0) if len(p1) else c0, c0)[keep0]
        r = np.where(m0, r0 + a * (r1[idx_c] - r0) if len(p1) else r0, r0)[keep0]
        parts = [(c, r, self.rad[s0][keep0], self.level[s0][keep0], p0[keep0])]
        if a >= 0.5:
            m1 = np.ones(len(p1), dtype=bool)
            m1[j] = False
            parts.append((c1[m1], r1[m1], self.rad[s1][m1], self.level[s1][m1], p1[m1]))
        return tuple(np.concatenate([q[i] for q in parts]) for i in range(5))

    def max_speed(self, f0: int) -> float:
        """Largest displacement (pixels) of a grain from source frame f0 to f0 + 1."""
        s0, s1 = self.rows_of(f0), self.rows_of(f0 + 1)
        p0, p1 = self.p[s0], self.p[s1]
        if len(p0) == 0 or len(p1) == 0:
            return 0.0
        idx = np.minimum(np.searchsorted(p1, p0), len(p1) - 1)
        m = p1[idx] == p0
        if not m.any():
            return 0.0
        dc = self.col[s1][idx[m]] - self.col[s0][m]
        dr = self.row[s1][idx[m]] - self.row[s0][m]
        return float(np.sqrt(dc * dc + dr * dr).max())


def _gain_field(camera: Camera, model: ImageModel) -> np.ndarray:
    u = (np.arange(camera.width) - (camera.width - 1) / 2) / max((camera.width - 1) / 2, 1)
    v = (np.arange(camera.height) - (camera.height - 1) / 2) / max((camera.height - 1) / 2, 1)
    uu, vv = np.meshgrid(u, v)
    return ((1.0 + model.gradient * uu) * (1.0 - model.vignette * (uu ** 2 + vv ** 2) / 2.0)).astype(np.float32)


def render_frames(tracks: pd.DataFrame, camera: Camera, *, model: ImageModel | None = None, fps: float | None = None,
                  source_fps: float = 130.0, frames: tuple[int, int] | None = None, seed: int = 0,
                  origin: float | None = None):
    """Draw the frames of a track table; a generator of ``(frame_index, uint8 image)``.

    Parameters
    ----------
    tracks : pandas.DataFrame
        ``frame, particle, x, y, diameter`` in mm (track coordinates, see :class:`Camera`);
        an optional ``flow_id`` makes flows follow one another as one recording
        (:func:`recording_frames`).
    camera : Camera
        Field of view and pixel size.
    model : ImageModel, optional
        The image model (default :class:`ImageModel()`).
    fps : float, optional
        Output frame rate (default ``source_fps``): output frame k is the instant k / fps after the
        first frame of the table, positions interpolated linearly between the table's frames.
    source_fps : float
        Frame rate of the table.
    frames : (int, int), optional
        Output frames [a, b) only (default all).
    seed : int
        Noise seed; frame k's noise depends on (seed, k) only, so any range gives the same pixels.
    origin : float, optional
        The table's frame (``vframe`` with flows) at output frame 0; default its first frame.

    Examples
    --------
    >>> tr = pd.DataFrame({"frame": [0, 1], "particle": 1, "x": [10.0, 11.0], "y": [10.0, 10.0],
    ...                    "diameter": 6.0})
    >>> cam = Camera.from_field(0.0, 0.0, 20.0, 20.0, pixel_scale=0.5)
    >>> imgs = dict(render_frames(tr, cam, model=ImageModel.preset("clean")))
    >>> sorted(imgs), imgs[0].shape, imgs[0].dtype.name
    ([0, 1], (41, 41), 'uint8')
    >>> int(imgs[0][20, 20]) > 150 > int(imgs[0][0, 0])      # lit disk on a dark background
    True
    """
    model = ImageModel() if model is None else model
    source_fps = real("source_fps", source_fps, positive=True)
    fps = source_fps if fps is None else real("fps", fps, positive=True)
    scene = _Scene(tracks, camera, model)
    ratio = source_fps / fps                      # source frames per output frame
    t0 = scene.f_first if origin is None else float(origin)
    n_out = int(math.floor((scene.f_last - t0) / ratio + 1e-9)) + 1 if scene.f_last >= t0 else 0
    a, b = (0, n_out) if frames is None else frames
    a, b = max(0, int(a)), min(n_out, int(b))
    gain = _gain_field(camera, model)
    acc = np.zeros((camera.height, camera.width), dtype=np.float32)
    tot = np.zeros_like(acc)
    from scipy.ndimage import gaussian_filter

    for k in range(a, b):
        tau_c = t0 + k * ratio
        span = model.exposure * ratio             # exposure in source frames
        if span > 0:
            v = max(scene.max_speed(int(math.floor(tau_c))), scene.max_speed(int(math.floor(tau_c)) - 1))
            n_sub = int(min(model.max_subsamples, max(1, math.ceil(v * span / 0.5))))
        else:
            n_sub = 1
        tot[:] = 0.0
        for q in range(n_sub):
            tau = tau_c + (span * ((q + 0.5) / n_sub - 0.5) if span > 0 else 0.0)
            tau = min(max(tau, scene.f_first), scene.f_last)
            c, r, rad, lev, _ = scene.at(tau)
            acc[:] = 0.0
            _draw(acc, c, r, rad, lev, model.background, model.rim_width, model.rim_depth)
            tot += acc
        img = (tot / n_sub + model.background) * gain
        if model.psf_sigma > 0:
            img = gaussian_filter(img, model.psf_sigma, mode="nearest")
        if model.full_well > 0 or model.read_noise > 0:
            rng = np.random.default_rng([int(seed), int(k)])
            if model.full_well > 0:
                img = rng.poisson(np.clip(img, 0, None) * model.full_well).astype(np.float32) / model.full_well
            if model.read_noise > 0:
                img = img + rng.normal(0.0, model.read_noise, size=img.shape).astype(np.float32)
        yield k, np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def true_positions(tracks: pd.DataFrame, camera: Camera, *, fps: float | None = None, source_fps: float = 130.0,
                   frames: tuple[int, int] | None = None, origin: float | None = None) -> pd.DataFrame:
    """The truth behind :func:`render_frames`: every grain at each output frame's mid-exposure.

    Returns ``frame, particle, x, y, diameter`` with ``frame`` the output frame and x, y in image
    coordinates (mm, y down from the top-left pixel's centre), the coordinates ``hopperflow track``
    writes; grains whose centre is outside the image are included (a caller crops as needed).
    """
    source_fps = real("source_fps", source_fps, positive=True)
    fps = source_fps if fps is None else real("fps", fps, positive=True)
    scene = _Scene(tracks, camera, ImageModel.preset("clean"))
    ratio = source_fps / fps
    t0 = scene.f_first if origin is None else float(origin)
    n_out = int(math.floor((scene.f_last - t0) / ratio + 1e-9)) + 1 if scene.f_last >= t0 else 0
    a, b = (0, n_out) if frames is None else frames
    out = []
    for k in range(max(0, a), min(n_out, b)):
        c, r, rad, _, p = scene.at(t0 + k * ratio)
        out.append(pd.DataFrame({"frame": k, "particle": p, "x": c * camera.pixel_scale,
                                 "y": r * camera.pixel_scale, "diameter": rad * 2 * camera.pixel_scale}))
    if not out:
        return pd.DataFrame(columns=["frame", "particle", "x", "y", "diameter"])
    return pd.concat(out, ignore_index=True)


@dataclass
class RenderResult:
    """What :func:`render_run` wrote: the video, its sidecar JSON and the camera."""

    path: Path
    sidecar: Path
    n_frames: int
    camera: Camera
    info: dict = field(default_factory=dict)


def sidecar_path(video) -> Path:
    """The camera description written beside a rendered video: ``VIDEO.json``."""
    p = Path(video)
    return p.with_name(p.name + ".json")


def render_run(run_dir, out, *, pixel_scale: float = 0.2, fps: float | None = None, model: ImageModel | None = None,
               frames: tuple[int, int] | None = None, roi: tuple[float, float, float, float] | None = None,
               seed: int = 0, progress: bool = False) -> RenderResult:
    """Render a virtual-hopper run folder (``tracks.parquet`` + ``meta.json``) to a video.

    Parameters
    ----------
    run_dir : str or os.PathLike
        A folder written by ``hopperflow dem run``.
    out : str or os.PathLike
        ``.tif``/``.tiff``: one TIFF stack; any other name: a new folder of PNG frames.  A sidecar
        ``OUT.json`` describes the camera, the image model, the outlet in image coordinates and the
        flows' frame ranges.
    pixel_scale : float
        mm per pixel (default 0.2).
    fps : float, optional
        Output frame rate (default the run's).
    model : ImageModel, optional
        Noise, lighting and blur (default :class:`ImageModel()`).
    frames : (int, int), optional
        Output frames [a, b) of the recording (flows one after another).
    roi : (xmin, ymin, xmax, ymax), optional
        Field of view in the run's coordinates (mm); default the run's tracked window.
    seed : int
        Noise seed.
    progress : bool
        Show a progress bar.
    """
    from ._io import VideoWriter

    run_dir = Path(run_dir)
    tpath, mpath = run_dir / "tracks.parquet", run_dir / "meta.json"
    for p in (tpath, mpath):
        if not p.exists():
            raise DataFileError(f"{run_dir}: not a virtual-hopper run folder (no {p.name})")
    try:
        meta = json.loads(mpath.read_text())
    except ValueError as exc:
        raise DataFileError(f"{mpath}: not JSON ({exc})") from None
    try:
        tracks = pd.read_parquet(tpath, columns=["flow_id", "frame", "particle", "x", "y", "diameter"])
    except Exception as exc:  # noqa: BLE001
        raise DataFileError(f"{tpath}: cannot be read ({type(exc).__name__}: {exc})") from None
    if len(tracks) == 0:
        raise DataFileError(f"{tpath}: no rows")
    y_up = bool(meta.get("y_up", True))
    source_fps = float(meta.get("fps", 130.0))
    model = ImageModel() if model is None else model
    if roi is None:
        fov = meta.get("field_of_view_mm", {})
        if y_up and "x" in fov and "y_up" in fov:
            roi = (fov["x"][0], fov["y_up"][0], fov["x"][1], fov["y_up"][1])
        else:
            roi = (tracks["x"].min(), tracks["y"].min(), tracks["x"].max(), tracks["y"].max())
    camera = Camera.from_field(*[float(v) for v in roi], pixel_scale=pixel_scale, y_up=y_up)
    rec = recording_frames(tracks)
    flows = rec.attrs["flows"]
    fps_out = source_fps if fps is None else real("fps", fps, positive=True)
    ratio = source_fps / fps_out
    n_total = int(math.floor((rec["vframe"].max() - rec["vframe"].min()) / ratio + 1e-9)) + 1
    a, b = (0, n_total) if frames is None else (max(0, int(frames[0])), min(n_total, int(frames[1])))
    if b <= a:
        raise ParameterError(f"parameter 'frames' selects no frame of the {n_total} of {run_dir}")
    # only the source frames the selection needs (one on each side for interpolation and blur)
    lo = rec["vframe"].min() + math.floor(a * ratio) - 2
    hi = rec["vframe"].min() + math.ceil((b - 1) * ratio) + 2
    sub = rec[(rec["vframe"] >= lo) & (rec["vframe"] <= hi)]
    v0 = rec["vframe"].min()
    if len(sub) == 0:
        raise ParameterError(f"parameter 'frames' selects no frame of {run_dir}")
    oc = meta.get("outlet_center")
    info = {
        "format": "hopperflow-video/1",
        "source": str(run_dir),
        "pixel_scale": camera.pixel_scale,
        "fps": fps_out,
        "source_fps": source_fps,
        "frames": [a, b],
        "n_frames": b - a,
        "camera": camera.to_dict(),
        "image_model": asdict(model),
        "seed": int(seed),
        "coordinates": "image coordinates: x = column * pixel_scale, y = row * pixel_scale (mm), y down",
        "outlet_center_mm": list(camera.to_image_mm(*oc)) if oc else None,
        "outlet_center_px": list(camera.to_pixels(*oc)) if oc else None,
        "outlet_width_mm": meta.get("outlet_width"),
        "diameters_mm": meta.get("diameters_mm", [6.0, 7.4, 8.6]),
        "flows": [{"flow_id": fl["flow_id"], "frame_first": int(math.ceil(fl["vframe_first"] / ratio - 1e-9)) - a,
                   "n_frames": int(fl["n_frames"] / ratio)} for fl in flows],
    }
    if oc:
        col, row = camera.to_pixels(*oc)
        if not (0 <= col < camera.width and 0 <= row < camera.height):
            raise ParameterError(f"parameter 'roi' {tuple(roi)} leaves the outlet {tuple(oc)} out of the field of view")
    out = Path(out)
    gen = render_frames(sub, camera, model=model, fps=fps_out, source_fps=source_fps, frames=(a, b), seed=seed,
                        origin=v0)
    with _progress(progress, b - a, "render") as bar, VideoWriter(out, description=json.dumps(info)) as w:
        for _k, img in gen:
            w.write(img)
            bar.update(1)
    sc = sidecar_path(out)
    from ..io._atomic import atomic_path

    with atomic_path(sc) as tmp:
        tmp.write_text(json.dumps(info, indent=2))
    return RenderResult(path=out, sidecar=sc, n_frames=b - a, camera=camera, info=info)


class _NoBar:
    def update(self, n=1):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def _progress(on: bool, total: int, desc: str):
    if not on:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="frame")
