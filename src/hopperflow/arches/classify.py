"""Telling pauses from permanent clogs by their arch, and the early warning built on it.

Two linear models from scikit-learn (the optional ``hopperflow[ml]`` extra): an L2 logistic
regression and a linear support-vector machine, each behind a median imputer (for a feature that
is NaN, e.g. the angles of a two-grain arch) and a standard scaler.  The positive class is
*clog*: scores and probabilities grow with the chance that a stop is permanent, and a positive
weight means that a larger value of the (standardised) feature points to a clog.

:func:`evaluate_classifiers` reports the stratified k-fold cross-validated ROC AUC of each model
with a bootstrap confidence interval (events resampled with replacement within each class, the
out-of-fold scores kept fixed), the weights of the model refitted on all events, and the ROC
curve.  :class:`ClogPredictor` is the early warning: fitted on labelled stops, it gives, from the
arch in the frame at the start of a new stop, the probability that the stop is permanent.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from .._validate import count, real
from ..errors import ParameterError, SchemaError

__all__ = ["DEFAULT_FEATURES", "MODELS", "ClassifierReport", "evaluate_classifiers", "ClogPredictor"]

#: Features used by default (columns of an arch table).
DEFAULT_FEATURES: tuple[str, ...] = ("n_grains", "width", "height", "angle_min", "angle_std", "angle_max",
                                     "n_defects", "aspect_ratio")
#: The models known.
MODELS: tuple[str, ...] = ("logistic", "svm")


def _sklearn():
    try:
        import sklearn  # noqa: F401
    except ImportError:  # pragma: no cover - depends on the environment
        raise ParameterError("the arch classifier needs scikit-learn: pip install 'hopperflow[ml]'") from None
    from sklearn.impute import SimpleImputer
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import LinearSVC

    return SimpleImputer, LogisticRegression, make_pipeline, StandardScaler, LinearSVC


def _pipeline(model: str, C: float, seed: int):
    SimpleImputer, LogisticRegression, make_pipeline, StandardScaler, LinearSVC = _sklearn()
    if model == "logistic":
        est = LogisticRegression(C=C, max_iter=2000)
    elif model == "svm":
        est = LinearSVC(C=C, max_iter=20000, random_state=seed)
    else:
        raise ParameterError(f"parameter 'model' must be one of {', '.join(MODELS)}, got {model!r}")
    return make_pipeline(SimpleImputer(strategy="median", keep_empty_features=True), StandardScaler(), est)


def _design(arches: pd.DataFrame, features, *, labelled: bool):
    missing = [c for c in ("status", *features) if c not in arches.columns]
    if labelled and "outcome" not in arches.columns:
        missing.append("outcome")
    if missing:
        raise SchemaError(f"arch table: missing column(s) {', '.join(missing)}")
    sel = (arches["status"] == "ok").to_numpy().copy()
    if labelled:
        sel &= arches["outcome"].isin(["pause", "clog"]).to_numpy()
    X = arches.loc[sel, list(features)].to_numpy(float)
    y = (arches.loc[sel, "outcome"] == "clog").to_numpy(int) if labelled else None
    return sel, X, y


def _auc(y, s):
    """ROC AUC by the Mann-Whitney statistic (ties count one half)."""
    from scipy.stats import rankdata

    n1 = int(y.sum())
    n0 = y.size - n1
    ranks = rankdata(s)
    return (ranks[y == 1].sum() - n1 * (n1 + 1) / 2) / (n1 * n0)


@dataclass(frozen=True)
class ClassifierReport:
    """Cross-validated performance of one model.

    Attributes
    ----------
    model : str
        'logistic' or 'svm'.
    auc : float
        Out-of-fold ROC AUC (clog positive).
    auc_ci : (float, float)
        Bootstrap percentile confidence interval of ``auc``.
    confidence : float
        Its level.
    fold_auc : numpy.ndarray
        AUC within each fold.
    weights : pandas.Series
        Coefficients on the standardised features of the model refitted on all events (positive:
        larger value, more likely a clog), plus ``intercept``.
    scores : pandas.DataFrame
        ``event_id, frame, outcome, score`` with the out-of-fold decision score of every event
        (for 'logistic', the log-odds of a clog).
    roc : pandas.DataFrame
        ``fpr, tpr, threshold`` of the out-of-fold ROC curve.
    n_pause, n_clog : int
        Events of each class used.
    """

    model: str
    auc: float
    auc_ci: tuple[float, float]
    confidence: float
    fold_auc: np.ndarray
    weights: pd.Series
    scores: pd.DataFrame
    roc: pd.DataFrame
    n_pause: int
    n_clog: int


def evaluate_classifiers(arches: pd.DataFrame, *, features=DEFAULT_FEATURES, models=MODELS, n_splits: int = 5,
                         n_bootstrap: int = 1000, confidence: float = 0.95, C: float = 1.0,
                         seed: int = 0) -> dict:
    """Stratified k-fold cross-validation of pause-vs-clog classifiers on arch features.

    Parameters
    ----------
    arches : pandas.DataFrame
        An arch table (:func:`hopperflow.arches.find_arches`); rows with status 'ok' and outcome
        'pause' or 'clog' are used.
    features : sequence of str
        Feature columns.
    models : sequence of {'logistic', 'svm'}
        Which models to evaluate.
    n_splits : int
        Folds (>= 2; at most the size of the smaller class).
    n_bootstrap : int
        Bootstrap resamples for the AUC interval (>= 100).
    confidence : float
        Level of the interval, in (0, 1).
    C : float
        Inverse regularisation strength (> 0) of both models.
    seed : int
        Seeds the fold split and the bootstrap.

    Returns
    -------
    dict
        model name -> :class:`ClassifierReport`.

    Raises
    ------
    SchemaError
        A feature column is missing.
    ParameterError
        Fewer than ``n_splits`` events in a class, or a bad parameter.
    """
    _sklearn()  # one line naming the extra when scikit-learn is missing
    from sklearn.metrics import roc_curve
    from sklearn.model_selection import StratifiedKFold

    features = list(features)
    n_splits = count("n_splits", n_splits, minimum=2)
    n_bootstrap = count("n_bootstrap", n_bootstrap, minimum=100)
    confidence = real("confidence", confidence)
    if not 0 < confidence < 1:
        raise ParameterError(f"parameter 'confidence' must be in (0, 1), got {confidence!r}")
    C = real("C", C, positive=True)
    for m in models:
        if m not in MODELS:
            raise ParameterError(f"parameter 'model' must be one of {', '.join(MODELS)}, got {m!r}")
    sel, X, y = _design(arches, features, labelled=True)
    n_clog = int(y.sum())
    n_pause = int(y.size - n_clog)
    if min(n_clog, n_pause) < n_splits:
        raise ParameterError(f"need at least n_splits={n_splits} arches of each class (status ok), "
                             f"got {n_pause} pauses and {n_clog} clogs")
    ids = arches.loc[sel, ["event_id", "frame"]].reset_index(drop=True) if "frame" in arches.columns else \
        arches.loc[sel, ["event_id"]].reset_index(drop=True)
    skf = StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=seed)
    splits = list(skf.split(X, y))
    rng = np.random.default_rng(seed)
    pos = np.flatnonzero(y == 1)
    neg = np.flatnonzero(y == 0)
    boots = [np.concatenate([rng.choice(pos, pos.size), rng.choice(neg, neg.size)]) for _ in range(n_bootstrap)]
    alpha = 1.0 - confidence
    out = {}
    for m in models:
        oof = np.zeros(y.size)
        fold_auc = []
        for train, test in splits:
            pipe = _pipeline(m, C, seed).fit(X[train], y[train])
            oof[test] = pipe.decision_function(X[test])
            fold_auc.append(_auc(y[test], oof[test]))
        auc = float(_auc(y, oof))
        bs = np.array([_auc(y[b], oof[b]) for b in boots])
        lo, hi = np.quantile(bs, [alpha / 2, 1 - alpha / 2])
        full = _pipeline(m, C, seed).fit(X, y)
        est = full[-1]
        weights = pd.Series(np.append(est.coef_.ravel(), est.intercept_.ravel()[0]), index=features + ["intercept"])
        fpr, tpr, thr = roc_curve(y, oof)
        scores = ids.copy()
        scores["outcome"] = np.where(y == 1, "clog", "pause")
        scores["score"] = oof
        out[m] = ClassifierReport(model=m, auc=auc, auc_ci=(float(lo), float(hi)), confidence=confidence,
                                  fold_auc=np.asarray(fold_auc), weights=weights, scores=scores,
                                  roc=pd.DataFrame({"fpr": fpr, "tpr": tpr, "threshold": thr}),
                                  n_pause=n_pause, n_clog=n_clog)
    return out


class ClogPredictor:
    """Early warning: the probability that a stop is a permanent clog, from its arch.

    A logistic regression (median imputer, standard scaler) on arch features, fitted on labelled
    stops; apply it to the arch in the frame at the start of a new stop (``find_arches(...,
    frame='first')``).

    Parameters
    ----------
    features : sequence of str
        Feature columns of the arch table.
    C : float
        Inverse regularisation strength, > 0.

    Examples
    --------
    >>> from hopperflow.arches import Outlet, find_arches, synthetic_snapshots
    >>> snaps, _ = synthetic_snapshots(60, seed=2)
    >>> arches = find_arches(snaps, Outlet(center=(0.0, 0.0), width=3.86 * 8.6))
    >>> p = ClogPredictor().fit(arches).predict_proba(arches)
    >>> bool(p[arches["outcome"] == "clog"].mean() > p[arches["outcome"] == "pause"].mean())
    True
    """

    def __init__(self, *, features=DEFAULT_FEATURES, C: float = 1.0) -> None:
        self.features = list(features)
        self.C = real("C", C, positive=True)
        self._pipe = None
        self._loaded = None

    def fit(self, arches: pd.DataFrame) -> "ClogPredictor":
        """Fit on an arch table with known outcomes (status 'ok' rows); returns self."""
        _, X, y = _design(arches, self.features, labelled=True)
        if y.size == 0 or y.min() == y.max():
            raise ParameterError(f"the training arches need both pauses and clogs (status ok), got "
                                 f"{int((y == 0).sum())} pauses and {int(y.sum())} clogs")
        self._pipe = _pipeline("logistic", self.C, 0).fit(X, y)
        self._loaded = None
        return self

    @property
    def weights(self) -> pd.Series:
        """Coefficients on the standardised features (positive: towards a clog) and the intercept."""
        params = self._params()
        return pd.Series(np.append(params["coef"], params["intercept"]), index=self.features + ["intercept"])

    def predict_proba(self, arches: pd.DataFrame) -> np.ndarray:
        """P(clog) for every row of an arch table; NaN where no arch was found (status not 'ok')."""
        params = self._params()
        sel, X, _ = _design(arches, self.features, labelled=False)
        p = np.full(len(arches), np.nan)
        if X.shape[0]:
            X = np.where(np.isnan(X), params["median"], X)
            z = (X - params["mean"]) / params["scale"]
            from scipy.special import expit

            p[sel] = expit(z @ params["coef"] + params["intercept"])
        return p

    def _params(self) -> dict:
        if self._pipe is None and getattr(self, "_loaded", None) is None:
            raise AttributeError("the predictor is not fitted: call fit() first")
        if self._pipe is None:
            return self._loaded
        imp, sc, est = self._pipe[0], self._pipe[1], self._pipe[-1]
        return {"median": np.asarray(imp.statistics_, float), "mean": np.asarray(sc.mean_, float),
                "scale": np.asarray(sc.scale_, float), "coef": np.asarray(est.coef_, float).ravel(),
                "intercept": float(est.intercept_.ravel()[0])}

    def to_dict(self) -> dict:
        """The fitted model as plain numbers (JSON-able): features, imputer medians, scaler mean and
        scale, coefficients, intercept.  Predicting from it needs no scikit-learn."""
        params = self._params()
        return {"model": "logistic", "positive_class": "clog", "features": list(self.features), "C": self.C,
                **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in params.items()}}

    @classmethod
    def from_dict(cls, data: dict) -> "ClogPredictor":
        """Rebuild a fitted predictor from :meth:`to_dict` output.

        Examples
        --------
        >>> d = {"features": ["width"], "C": 1.0, "median": [30.0], "mean": [30.0], "scale": [2.0],
        ...      "coef": [-1.0], "intercept": 0.0}
        >>> p = ClogPredictor.from_dict(d).predict_proba(pd.DataFrame({"status": ["ok"], "width": [30.0]}))
        >>> float(p[0])
        0.5
        """
        try:
            feats = list(data["features"])
            params = {k: np.asarray(data[k], float) for k in ("median", "mean", "scale", "coef")}
            params["intercept"] = float(data["intercept"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"not a ClogPredictor model: {exc!r}") from None
        if any(v.shape != (len(feats),) for v in params.values() if isinstance(v, np.ndarray)):
            raise ParameterError(f"not a ClogPredictor model: parameter lengths differ from {len(feats)} features")
        out = cls(features=feats, C=data.get("C", 1.0))
        out._loaded = params
        return out
