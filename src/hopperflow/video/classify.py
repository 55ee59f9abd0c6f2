"""Size classes from the video itself: a Gaussian mixture over the features' apparent diameters.

The apparent diameter of a located disk (:func:`hopperflow.video.locate.locate_frame`, ``size``)
is its true diameter less a nearly constant amount that depends on the optics, the lighting and
the threshold.  So the classes are not read off the nominal diameters: a mixture of as many
Gaussians as there are classes is fitted to the features of many frames, its components are ranked
by mean and matched in order to the given diameters, and each feature gets the posterior
probabilities of the classes.  The fit reports how ambiguous each class is.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ParameterError

__all__ = ["SizeClassifier"]

#: an apparent diameter this far (relative) from every given diameter matches none
MATCH_TOLERANCE = 0.3


@dataclass
class SizeClassifier:
    """A fitted mixture: class means and widths of the apparent diameter (mm) and the weights.

    Use :meth:`fit`; :meth:`log_proba` gives each feature's class log-probabilities and
    :attr:`report` one row per class (``diameter``, ``apparent_mean``, ``apparent_sd``, ``weight``,
    ``n``, ``ambiguous`` (share of its features with a posterior below 0.9) and
    ``misclassified`` (the mixture's own estimate of the share of its features given another class)).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> sizes = np.concatenate([rng.normal(d - 0.3, 0.08, 500) for d in (6.0, 7.4, 8.6)])
    >>> c = SizeClassifier.fit(sizes, diameters=(6.0, 7.4, 8.6))
    >>> [round(m, 1) for m in c.means]
    [5.7, 7.1, 8.3]
    >>> c.classify(np.array([5.6, 7.2, 8.4])).tolist()
    [0, 1, 2]
    """

    diameters: tuple[float, ...]
    means: list[float]
    sds: list[float]
    weights: list[float]
    report: list[dict] = field(default_factory=list)

    @classmethod
    def fit(cls, sizes_mm, *, diameters=(6.0, 7.4, 8.6), max_samples: int = 50_000, seed: int = 0) -> "SizeClassifier":
        """Fit the mixture to apparent diameters (mm) of features of many frames.

        Raises
        ------
        ParameterError
            No features; or most features match none of the diameters within 30% (a wrong pixel
            scale or wrong diameters); or the fitted classes do not fall near the diameters.
        """
        from sklearn.mixture import GaussianMixture

        d = np.asarray(sorted(float(v) for v in diameters))
        if len(d) == 0 or (d <= 0).any():
            raise ParameterError(f"parameter 'diameters' must be positive, got {list(diameters)}")
        a = np.asarray(sizes_mm, dtype=float)
        a = a[np.isfinite(a)]
        if len(a) == 0:
            raise ParameterError("no grain was found to calibrate the size classes on")
        rel = np.min(np.abs(a[:, None] / d[None, :] - 1.0), axis=1)
        if np.median(rel) > MATCH_TOLERANCE:
            raise ParameterError(
                f"with this pixel scale no grain matches any of the diameters {', '.join(f'{v:g}' for v in d)} mm: "
                f"the located grains are {np.median(a):.3g} mm across (median of {len(a)}; 5-95%: "
                f"{np.percentile(a, 5):.3g}-{np.percentile(a, 95):.3g} mm); check --pixel-scale and --diameters")
        a = a[rel <= MATCH_TOLERANCE]
        rng = np.random.default_rng(seed)
        if len(a) > max_samples:
            a = rng.choice(a, max_samples, replace=False)
        if len(d) == 1:
            return cls._finish(d, [float(a.mean())], [float(a.std() or 1e-3)], [1.0], a)
        if len(a) < 10 * len(d):
            raise ParameterError(f"only {len(a)} grains found to calibrate {len(d)} size classes on (need {10 * len(d)})")
        # a common offset between apparent and true diameters, then the mixture
        shift = float(np.median(a - d[np.argmin(np.abs(a[:, None] - d[None, :]), axis=1)]))
        gm = GaussianMixture(n_components=len(d), covariance_type="full", means_init=(d + shift)[:, None],
                             random_state=seed, max_iter=300, tol=1e-6)
        gm.fit(a[:, None])
        order = np.argsort(gm.means_[:, 0])
        means = gm.means_[order, 0]
        sds = np.sqrt(gm.covariances_[order, 0, 0])
        w = gm.weights_[order]
        bad = np.abs(means - d) / d > MATCH_TOLERANCE
        if bad.any() or (np.diff(means) <= 0).any():
            raise ParameterError(
                f"the grains' sizes do not fall into the classes {', '.join(f'{v:g}' for v in d)} mm: mixture means "
                f"{', '.join(f'{v:.3g}' for v in means)} mm; check --pixel-scale and --diameters")
        return cls._finish(d, means.tolist(), sds.tolist(), w.tolist(), a)

    @classmethod
    def _finish(cls, d, means, sds, w, a) -> "SizeClassifier":
        c = cls(diameters=tuple(float(v) for v in d), means=[float(v) for v in means],
                sds=[max(float(v), 1e-3) for v in sds], weights=[float(v) for v in w])
        lp = c.log_proba(a)
        post = np.exp(lp)
        k = post.argmax(axis=1)
        c.report = []
        for j, dj in enumerate(c.diameters):
            mine = k == j
            n = int(mine.sum())
            c.report.append({
                "diameter": dj, "apparent_mean": c.means[j], "apparent_sd": c.sds[j], "weight": c.weights[j], "n": n,
                "ambiguous": float((post[mine, j] < 0.9).mean()) if n else float("nan"),
                "misclassified": float(1.0 - post[mine, j].mean()) if n else float("nan"),
            })
        return c

    def log_proba(self, sizes_mm) -> np.ndarray:
        """Class log-posteriors, shape (n, number of classes)."""
        a = np.asarray(sizes_mm, dtype=float)[:, None]
        m, s, w = np.asarray(self.means), np.asarray(self.sds), np.asarray(self.weights)
        ll = -0.5 * ((a - m) / s) ** 2 - np.log(s) + np.log(np.maximum(w, 1e-300))
        ll -= ll.max(axis=1, keepdims=True)
        return ll - np.log(np.exp(ll).sum(axis=1, keepdims=True))

    def classify(self, sizes_mm) -> np.ndarray:
        """The most probable class index of each feature."""
        return self.log_proba(sizes_mm).argmax(axis=1)

    def to_dict(self) -> dict:
        return {"diameters": list(self.diameters), "means": self.means, "sds": self.sds, "weights": self.weights,
                "classes": self.report}
