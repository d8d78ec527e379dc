"""Where the misfit lives: tests of a fit's residuals for structure along the coordinates through
which physical effects act.

A missing effect leaves its mark where it acts: a lens term beyond the model's at large image radius,
a readout along the image rows, a clock error along the image motion, a transient in a window of
time, a tracker that drifts along a track's age. This module tests the recorded residuals of one fit
(``recording.FitRecord``) bin by bin along each such coordinate, and reports the bins where they are
systematic — whether or not any candidate effect of ``factors.effects`` explains them. It answers
"where does the model fail?", which the effect tests (which effect explains it?) cannot when the
effect is none of the candidates.

Coordinates (``COORDINATES``; each observation's value, or its landmark's):

============ ======== ==========================================================================
name         unit     value
============ ======== ==========================================================================
time         s        the observation's image time, from the first image (no camera: the first IMU sample)
radius       px       distance of the measured pixel from the principal point
row          px       the measured pixel's image row
field        px       the cell of a ``FIELD_GRID`` grid over the image (``where`` = [u lo, u hi, v lo, v hi])
speed        px/s     the track's image speed at the observation (from its other observations)
angular_rate rad/s    the IMU's mean angular rate over the interval that ends at the image
track_age    images   images since the track's first observation in this landmark
parallax     px       the landmark's image travel: first to last observation of its track
SENSOR       s        each aiding sensor's measurement time, same origin (its innovations' excess only)
============ ======== ==========================================================================

Two statistics per bin, both **self-normalized over landmarks** (the observations of one track are
correlated; a landmark is the independent unit), so that no noise level is assumed and one outlier
track cannot make a bin significant (its sum dominates the numerator and the denominator alike):

- **mean** of a residual component ``y`` (px): ``z = Σ_b y / √(Σ_l (Σ_{b,l} y)²)``, the sums over the
  bin's observations and, inside the root, per landmark ``l``; ``z ~ N(0, 1)`` when the residual has no
  systematic part there. Components: image ``u``/``v`` (time, field), ``radial``/``tangential``
  (radius), ``along``/``across`` the track's image motion (row, speed, rate, age);
- **excess** (one-sided: only where the model fits worse) of the χ² over its level in the run: each landmark's
  innovation ``d²`` as a normal score (``wilson_hilferty``: N(0, 1) under the model for every dof, a cube root
  so that one landmark 200× its χ² counts like ~20 σ, not 200), less the run's mean score, given to each of its
  observations; the same self-normalized sum. It finds a span where the model fits
  worse than elsewhere (a takeoff, a corner of the image), not a level: the level is the χ² band's.

All bins of all coordinates and components are one family: a bin is significant when its two-sided
p is below ``ALPHA / n_tests`` (Bonferroni; ``ALPHA`` is the diagnosis's family-wise false-alarm
probability, ``effect_tests.ALPHA``). Adjacent significant bins of one coordinate and component with
the same sign are one location, tested again as one span. Each location reports ``excess_share``:
the share of the fit's excess χ² (``Σ (d² − dof)``, uncapped) that its observations carry.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .effect_tests import ALPHA, log10_chi2_sf
from .recording import FitRecord
from .residuals import OUTLIER_PX

BINS = 12  # bins along each coordinate (equal width between its 0.1 % and 99.9 % quantiles)
FIELD_GRID = (4, 3)  # cells of the image field: columns, rows
MIN_OBSERVATIONS = 30  # a bin needs this many observations ...
MIN_LANDMARKS = 10  # ... of this many landmarks to be tested
TIME_BIN_S = 1.0  # the shortest window of time tested [s]

# name -> (unit, components of the mean statistic, what kind of physics lives there: docs/diagnosis.md)
COORDINATES = {
    "time": ("s", ("u", "v", "along"), "clock drift, a transient (takeoff, a bump), initialization, a time-varying calibration"),
    "radius": ("px", ("radial", "tangential"), "the lens: a distortion term or model beyond the candidates, the focal length"),
    "row": ("px", ("along", "across"), "the readout: a rolling shutter, a row-dependent timing"),
    "field": ("px", ("u", "v"), "a local lens defect, a decentred lens, the principal point"),
    "speed": ("px/s", ("along", "across"), "timing (an offset, a drifting clock, the readout) and motion blur"),
    "angular_rate": ("rad/s", ("along", "across"), "gyroscope scale or misalignment, timing under rotation"),
    "track_age": ("images", ("along", "across"), "tracker drift along a track (feature template updates)"),
    "parallax": ("px", (), "scale, the extrinsic translation, depth-dependent errors"),
}
AIDING_PHYSICS = "the aiding sensor: its bias, lever arm, clock or a dropout"
# what a residual component says, before where it is (the physics of a location: component, then coordinate)
COMPONENT_PHYSICS = {
    "along": "the residual runs along the image motion: timing or blur",
    "across": "the residual runs across the image motion: a rotation or the lens",
    "radial": "the residual is radial: the lens",
    "tangential": "the residual is tangential: a decentred lens or a roll about the optical axis",
    "u": "the residual has one image direction: the principal point, the extrinsics or the lens",
    "v": "the residual has one image direction: the principal point, the extrinsics or the lens",
    "excess": "the model fits worse there than in the rest of the run",
}


@dataclass
class Location:
    """One span of one coordinate where the residuals are systematic (module docstring)."""

    coordinate: str  # a key of COORDINATES, or an aiding sensor's name (its measurement time)
    where: list  # [lo, hi] (field: [u lo, u hi, v lo, v hi])
    unit: str
    component: str  # the residual component of the mean statistic, or "excess"
    statistic: float  # z² ~ χ²(1) under no structure
    z: float  # signed: the component's sign, or more (> 0) / less χ² than elsewhere
    p_value: float  # per test, two-sided (an excess: one-sided); significant below the per-test threshold
    log10_p: float
    excess_share: float  # share of the fit's excess χ² its observations carry (NaN: no excess)
    mean: float  # mean component [px]; for "excess" the span's χ²/dof over the fit's
    observations: int
    landmarks: int
    physics: str  # what kind of effect lives there (COORDINATES)
    size: float = float("nan")  # the span's mean component (an excess: mean capped excess per observation), for removed_share

    def words(self) -> str:
        """The location in words: "image radius 412–520 px: radial residual +0.35 px, 8 % of the excess χ²"."""
        if self.coordinate == "field":
            span = (f"image cell u {self.where[0]:.0f}–{self.where[1]:.0f} px, v {self.where[2]:.0f}–"
                    f"{self.where[3]:.0f} px")
        else:
            lo, hi = self.where
            name = {"time": "time", "radius": "image radius", "row": "image row", "speed": "image speed",
                    "angular_rate": "angular rate", "track_age": "track age", "parallax": "track parallax"}.get(
                        self.coordinate, f"{self.coordinate} time")
            span = f"{name} {_num(lo)}–{_num(hi)} {self.unit}"
        if self.component == "excess":
            what = f"χ²/dof {self.mean:.2g}× the run's"
        else:
            what = f"{self.component} residual {self.mean:+.2g} px"
        share = ("" if not np.isfinite(self.excess_share) else
                 f", {100 * self.excess_share:.0f} % of the excess χ²" if self.excess_share <= 1.0 else
                 ", more than all of the excess χ² (the rest of the run fits better than its noise model)")
        return f"{span}: {what}{share}"

    def as_json(self) -> dict:
        out = asdict(self)
        for k, v in out.items():
            if isinstance(v, float) and not math.isfinite(v):
                out[k] = None
        out["where"] = [float(x) for x in self.where]
        return out


@dataclass
class MisfitLocation:
    """The tests of one fit: every significant location (most significant first) and the family's size."""

    locations: list  # [Location]
    tests: int  # bins tested, all coordinates and components (the Bonferroni family)
    alpha: float
    excess_chi2: float  # Σ (d² − dof) of the fit's landmarks
    peak: dict | None = None  # excess_peak: where in time the excess is most concentrated (a description)

    @property
    def threshold(self) -> float:
        return self.alpha / max(self.tests, 1)

    @property
    def localized(self) -> bool:
        return bool(self.locations)

    def as_json(self) -> dict:
        return {"locations": [x.as_json() for x in self.locations], "tests": int(self.tests), "alpha": self.alpha,
                "per_test_threshold": self.threshold, "excess_chi2": float(self.excess_chi2),
                "excess_peak": None if self.peak is None else dict(self.peak, words=peak_words(self.peak, self.threshold))}


def _num(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


def _observations(fit: FitRecord, camera, image_t_s: np.ndarray, t0_s: float):
    """Per observation of the fit's landmarks (residuals beyond OUTLIER_PX left out): its landmark, the
    residual (N, 2) [px] and each coordinate's value; and per landmark the excess weights' inputs."""
    L = fit.landmarks
    r = np.asarray(L.residual_px, dtype=float).reshape(-1, 2)
    lm = np.asarray(L.landmark, dtype=int)
    ok = np.all(np.isfinite(r), axis=1) & (np.linalg.norm(r, axis=1) < OUTLIER_PX)
    uv = np.asarray(L.uv, dtype=float).reshape(-1, 2)
    img = np.asarray(L.image, dtype=int)
    vel = _velocity_without_own_noise(lm, np.asarray(image_t_s, dtype=float)[img], uv)
    coords = {}
    t = np.asarray(image_t_s, dtype=float)
    coords["time"] = t[img] - t0_s if len(t) else np.zeros(len(img))
    d = uv - np.array([camera.cu, camera.cv])
    rad = np.linalg.norm(d, axis=1)
    coords["radius"] = rad
    coords["row"] = uv[:, 1]
    coords["field"] = uv
    speed = np.linalg.norm(vel, axis=1)  # NaN where a track of two leaves no other observation
    coords["speed"] = speed
    rate = np.full(len(img), np.nan)
    if len(fit.imu.step):
        w = np.linalg.norm(np.asarray(fit.imu.gyro, dtype=float), axis=1)
        table = np.full(int(max(img.max(initial=0), np.max(fit.imu.step)) + 1), np.nan)
        table[np.asarray(fit.imu.step, dtype=int)] = w
        rate = table[img]
    coords["angular_rate"] = rate
    first = np.full(int(lm.max(initial=-1)) + 1, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(first, lm, img)
    coords["track_age"] = (img - first[lm]).astype(float)
    # parallax: image travel of the landmark's track, first to last observation (rows of a track contiguous)
    n_lm = len(first)
    lo_i = np.full(n_lm, -1)
    hi_i = np.full(n_lm, -1)
    idx = np.arange(len(lm))
    if len(lm):
        lo_i[lm[::-1]] = idx[::-1]
        hi_i[lm] = idx
    travel = np.zeros(n_lm)
    have = lo_i >= 0
    travel[have] = np.linalg.norm(uv[hi_i[have]] - uv[lo_i[have]], axis=1)
    coords["parallax"] = travel[lm]
    # components
    e_rad = d / np.maximum(rad, 1e-9)[:, None]
    with np.errstate(invalid="ignore"):
        e_vel = vel / np.maximum(speed, 1e-9)[:, None]
    moving = np.nan_to_num(speed) > 1e-6
    comp = {"u": r[:, 0], "v": r[:, 1], "radial": np.sum(r * e_rad, axis=1),
            "tangential": r[:, 1] * e_rad[:, 0] - r[:, 0] * e_rad[:, 1],
            "along": np.where(moving, np.sum(r * e_vel, axis=1), np.nan),
            "across": np.where(moving, r[:, 1] * e_vel[:, 0] - r[:, 0] * e_vel[:, 1], np.nan)}
    return ok, lm, r, coords, comp


def _velocity_without_own_noise(track_of: np.ndarray, t: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Each observation's image velocity [px/s] from its track's *other* observations: the central
    difference of its neighbours inside a track, the difference of the next two at the track's first
    observation and of the previous two at its last; NaN for a track of two. The recorded velocity's
    one-sided differences at a track's ends contain the observation's own pixel noise, which is also in
    its residual: projected on that velocity the residual of a correct model has a mean of +0.04 px
    at the first observation (20 s of simulated data, 1 px noise), a location that is not there."""
    n = len(t)
    vel = np.full((n, 2), np.nan)
    if n < 3:
        return vel
    with np.errstate(divide="ignore", invalid="ignore"):  # two observations at one time: no velocity (NaN)
        return _neighbour_differences(track_of, t, uv, vel)


def _neighbour_differences(track_of, t, uv, vel):
    n = len(t)
    same = np.r_[track_of[1:] == track_of[:-1], False]  # i and i + 1 are one track
    prev_same = np.r_[False, same[:-1]]
    i = np.flatnonzero(same & prev_same)  # interior
    vel[i] = (uv[i + 1] - uv[i - 1]) / (t[i + 1] - t[i - 1])[:, None]
    first = np.flatnonzero(same & ~prev_same)
    first = first[(first + 2 < n)]
    first = first[same[first + 1]]
    vel[first] = (uv[first + 2] - uv[first + 1]) / (t[first + 2] - t[first + 1])[:, None]
    last = np.flatnonzero(~same & prev_same)
    last = last[last >= 2]
    last = last[prev_same[last - 1]]
    vel[last] = (uv[last - 1] - uv[last - 2]) / (t[last - 1] - t[last - 2])[:, None]
    vel[~np.all(np.isfinite(vel), axis=1)] = np.nan
    return vel


def wilson_hilferty(d2: np.ndarray, dof: np.ndarray) -> np.ndarray:
    """The normal score of ``d² ~ χ²(dof)`` (Wilson–Hilferty): ``((d²/k)^⅓ − (1 − 2/9k)) / √(2/9k)``, N(0, 1) for
    every dof under the model; a cube root, so a landmark 200× its χ² counts ~20 σ, not 200."""
    k = np.maximum(np.asarray(dof, dtype=float), 1.0)
    v = 2.0 / (9.0 * k)
    return (np.cbrt(np.maximum(np.asarray(d2, dtype=float), 0.0) / k) - (1.0 - v)) / np.sqrt(v)


def _excess_per_observation(fit: FitRecord, lm: np.ndarray, r: np.ndarray, ok: np.ndarray):
    """``(e, x, (total, dof), score)``: per observation its landmark's normal score (``wilson_hilferty``) less
    the run's mean score over the observations (the statistic: where the fit is worse than in the rest of the
    run), its share of the landmark's excess ``d² − dof`` in proportion to its squared pixel residual (for
    ``excess_share``), the fit's total excess and dof, and each landmark's score."""
    L = fit.landmarks
    d2 = np.asarray(L.d2, dtype=float)
    dof = np.asarray(L.dof, dtype=float)
    good = np.isfinite(d2) & (dof > 0)
    score = np.where(good, wilson_hilferty(np.nan_to_num(d2), dof), np.nan)
    use = ok & good[lm]
    mean = float(np.mean(score[lm][use])) if use.any() else 0.0
    e = np.where(use, score[lm] - mean, np.nan)
    w2 = np.nan_to_num(np.where(ok, np.sum(r * r, axis=1), 0.0))
    tot = np.bincount(lm, weights=w2, minlength=len(d2))
    share = np.where(tot[lm] > 0, w2 / np.where(tot[lm] > 0, tot[lm], 1.0), 0.0)
    x = np.where(good[lm], np.nan_to_num(d2 - dof)[lm] * share, 0.0)
    return e, x, (float(np.sum((d2 - dof)[good])), float(dof[good].sum())), score


def _self_normalized(y: np.ndarray, lm: np.ndarray, bins: np.ndarray, n_bins: int, n_lm: int):
    """Per bin: ``(z, n observations, n landmarks, sum)`` of the self-normalized landmark-clustered sum of ``y``."""
    sel = (bins >= 0) & np.isfinite(y)
    b, l, v = bins[sel], lm[sel], y[sel]
    s = np.bincount(b, weights=v, minlength=n_bins)
    n = np.bincount(b, minlength=n_bins)
    key = b.astype(np.int64) * n_lm + l
    uk, inv = np.unique(key, return_inverse=True)
    cs = np.bincount(inv, weights=v)
    kb = (uk // n_lm).astype(int)
    ss = np.bincount(kb, weights=cs * cs, minlength=n_bins)
    ng = np.bincount(kb, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(ss > 0, s / np.sqrt(ss), 0.0)
    return z, n, ng, s


def _edges(x: np.ndarray, n: int | None = None) -> np.ndarray:
    n = BINS if n is None else n  # at call time: rvio2_gtsam/options.py may rebind it
    x = x[np.isfinite(x)]
    if len(x) < MIN_OBSERVATIONS:
        return np.zeros(0)
    lo, hi = np.quantile(x, [0.001, 0.999])
    if not hi > lo:
        return np.zeros(0)
    return np.linspace(lo, hi, n + 1)


def _bin_index(x: np.ndarray, edges: np.ndarray) -> np.ndarray:
    if len(edges) < 2:
        return np.full(len(x), -1)
    i = np.searchsorted(edges, x, side="right") - 1
    i[x == edges[-1]] = len(edges) - 2
    i[~np.isfinite(x) | (i < 0) | (i > len(edges) - 2)] = -1
    return i


def _p(z: float, one_sided: bool = False) -> tuple[float, float]:
    """The p of a standard normal ``z`` and its log10 (computed as χ²(1) of z², which does not underflow):
    two-sided, or ``one_sided`` for z > 0 (an excess: only a span that fits *worse* than the rest is a
    location; one that fits better is its complement)."""
    from scipy.special import ndtr

    if one_sided:
        if z <= 0:
            return float(ndtr(-z)), math.log10(max(float(ndtr(-z)), 1e-300))
        return float(ndtr(-z)), log10_chi2_sf(z * z, 1) - math.log10(2.0)
    return float(2.0 * ndtr(-abs(z))), log10_chi2_sf(z * z, 1)


@dataclass
class _Group:
    """One coordinate and component: a value ``y`` per unit (observation or innovation), its bin, the
    bins' spans, the cluster (landmark) of each unit, and each unit's uncapped χ² excess."""

    coordinate: str
    unit: str
    component: str
    y: np.ndarray
    bins: np.ndarray
    spans: list
    cluster: np.ndarray
    excess: np.ndarray
    physics: str
    ordered: bool = True  # adjacent bins are neighbours (not the field's cells)
    level: object = None  # units -> the span's χ²/dof over the fit's (excess groups)


def _camera_groups(fit: FitRecord, camera, image_t_s, t0_s: float, time_bin_s: float):
    """Every camera group, and the landmarks' total excess χ² and dof."""
    ok, lm, r, coords, comp = _observations(fit, camera, image_t_s, t0_s)
    L = fit.landmarks
    excess, excess_raw, total, _ = _excess_per_observation(fit, lm, r, ok)
    d2, dof = np.asarray(L.d2, float), np.asarray(L.dof, float)
    good = np.isfinite(d2) & (dof > 0)
    rho = float(d2[good].sum() / dof[good].sum()) if good.any() else float("nan")

    def level(mask):  # the span's χ²/dof over the run's
        lms = np.unique(lm[mask])
        lms = lms[good[lms]]
        return float(d2[lms].sum() / max(dof[lms].sum(), 1) / rho) if rho > 0 else float("nan")

    out = []
    for name, (unit, comps, physics) in COORDINATES.items():
        x = coords[name]
        if name == "field":
            nu, nv = FIELD_GRID
            eu, ev = np.linspace(0, camera.width, nu + 1), np.linspace(0, camera.height, nv + 1)
            iu, iv = _bin_index(x[:, 0], eu), _bin_index(x[:, 1], ev)
            b = np.where((iu >= 0) & (iv >= 0), iv * nu + iu, -1)
            spans = [[eu[k % nu], eu[k % nu + 1], ev[k // nu], ev[k // nu + 1]] for k in range(nu * nv)]
        else:
            edges = _time_edges(x, time_bin_s) if name == "time" else _edges(x[ok])
            b = _bin_index(x, edges)
            spans = [[edges[k], edges[k + 1]] for k in range(max(len(edges) - 1, 0))]
        if not spans:
            continue
        b = np.where(ok, b, -1)
        for c in comps:
            out.append(_Group(name, unit, c, comp[c], b, spans, lm, excess_raw, physics, name != "field"))
        out.append(_Group(name, unit, "excess", excess, b, spans, lm, excess_raw, physics, name != "field", level))
    return out, total


def _aiding_groups(fit: FitRecord, t0_s: float, time_bin_s: float):
    """Each aiding sensor's innovations along its measurement time: the normal score (``wilson_hilferty``) over the
    sensor's mean (each innovation its own cluster), and the sensors' total excess χ² and dof."""
    out, total = [], [0.0, 0.0]
    by_sensor: dict = {}
    for (sensor, stamp), (d2, dof, _) in fit.aiding_nll.items():
        by_sensor.setdefault(sensor, []).append((stamp, d2, dof))
    for sensor, rows in sorted(by_sensor.items()):
        a = np.array(sorted(rows), dtype=float)
        t, d2, dof = a[:, 0] * 1e-9 - t0_s, a[:, 1], a[:, 2]
        good = np.isfinite(d2) & (dof > 0)
        t, d2, dof = t[good], d2[good], dof[good]
        if len(t) < MIN_OBSERVATIONS:
            continue
        score = wilson_hilferty(d2, dof)
        rho = float(d2.sum() / dof.sum())
        edges = _time_edges(t, time_bin_s)
        if len(edges) < 2:
            continue
        b = _bin_index(t, edges)
        raw = d2 - dof
        total[0] += float(raw.sum())
        total[1] += float(dof.sum())

        def level(mask, d2=d2, dof=dof, rho=rho):  # the span's χ²/dof over the sensor's
            return float(d2[mask].sum() / max(dof[mask].sum(), 1) / rho) if rho > 0 else float("nan")

        out.append(_Group(sensor, "s", "excess", score - score.mean(), b, [[edges[k], edges[k + 1]] for k in range(len(edges) - 1)],
                          np.arange(len(t)), raw, AIDING_PHYSICS, True, level))
    return out, total


def _time_edges(t: np.ndarray, time_bin_s: float) -> np.ndarray:
    """Windows of time of at least ``time_bin_s``, at most 30 over the run and with ``2 MIN_OBSERVATIONS`` units
    each on average (an aiding sensor at 20 Hz: windows of 3 s)."""
    t = t[np.isfinite(t)]
    if len(t) < MIN_OBSERVATIONS:
        return np.zeros(0)
    span = float(t.max() - t.min())
    if span <= 0:
        return np.zeros(0)
    nb = max(1, min(int(span // time_bin_s), 30, len(t) // (2 * MIN_OBSERVATIONS)))
    return np.linspace(t.min(), t.max(), nb + 1)


def locate(fit: FitRecord, camera, image_t_s, t0_s: float, alpha: float | None = None,
           time_bin_s: float | None = None) -> MisfitLocation:
    """The significant locations of ``fit``'s misfit (module docstring), most significant first.
    ``image_t_s``: every image's time [s] (the data set's, indexed as the record's ``image``; empty without a
    camera); ``t0_s``: the origin of the time coordinate (the first image; without a camera the first IMU sample)."""
    alpha = ALPHA if alpha is None else alpha  # at call time: rvio2_gtsam/options.py may rebind it
    time_bin_s = TIME_BIN_S if time_bin_s is None else time_bin_s
    image_t_s = np.asarray(image_t_s, dtype=float)
    groups, (excess, dof) = _camera_groups(fit, camera, image_t_s, t0_s, time_bin_s) \
        if camera is not None and len(fit.landmarks.d2) else ([], (0.0, 0.0))
    aiding, (excess_aiding, dof_aiding) = _aiding_groups(fit, t0_s, time_bin_s)
    groups += aiding
    total = excess + excess_aiding
    # the excess is shared out only where there is one beyond chance (4 σ of χ²: √(2 dof))
    shared = total if total > 4.0 * math.sqrt(2.0 * (dof + dof_aiding)) else float("nan")
    evaluated = []
    for g in groups:
        n_cl = int(g.cluster.max(initial=-1)) + 1
        z, n, ng, _ = _self_normalized(g.y, g.cluster, g.bins, len(g.spans), max(n_cl, 1))
        testable = (n >= MIN_OBSERVATIONS) & (ng >= MIN_LANDMARKS)
        evaluated.append((g, z, testable))
    n_tests = int(sum(int(np.sum(t)) for _, _, t in evaluated))
    threshold = alpha / max(n_tests, 1)
    out = []
    for g, z, testable in evaluated:
        sig = testable & (np.array([_p(v, g.component == "excess")[0] for v in z]) < threshold)
        runs = _runs(sig, np.sign(z)) if g.ordered else [[k] for k in np.flatnonzero(sig)]
        out.extend(_location(g, run, shared) for run in runs)
    out = [x for x in out if x.p_value < threshold]
    out.sort(key=lambda x: (x.log10_p, -x.statistic))
    return MisfitLocation(out, n_tests, alpha, total)


def _runs(sig: np.ndarray, sign: np.ndarray) -> list[list[int]]:
    """Maximal runs of adjacent significant bins with the same sign."""
    runs: list[list[int]] = []
    for k in np.flatnonzero(sig):
        if runs and runs[-1][-1] == k - 1 and sign[k] == sign[runs[-1][-1]]:
            runs[-1].append(int(k))
        else:
            runs.append([int(k)])
    return runs


def _location(g: _Group, run: list[int], total_excess: float) -> Location:
    """The span of bins ``run`` of group ``g`` tested again as one bin."""
    inside = np.isin(g.bins, run) & np.isfinite(g.y)
    n_cl = int(g.cluster.max(initial=-1)) + 1
    z, n, ng, _ = _self_normalized(g.y, g.cluster, np.where(inside, 0, -1), 1, max(n_cl, 1))
    zz = float(z[0])
    p, lp = _p(zz, g.component == "excess")
    where = list(g.spans[run[0]]) if not g.ordered else [g.spans[run[0]][0], g.spans[run[-1]][1]]
    share = float(np.sum(g.excess[inside]) / total_excess) if total_excess > 0 else float("nan")  # NaN: no excess
    mean = g.level(inside) if g.component == "excess" else float(np.mean(g.y[inside]))
    return Location(g.coordinate, [float(w) for w in where], g.unit, g.component, zz * zz, zz, p, lp, share, mean,
                    int(n[0]), int(ng[0]), f"{g.physics} ({COMPONENT_PHYSICS[g.component]})",
                    float(np.mean(g.y[inside])))


def statistic_at(fit: FitRecord, location: Location, camera, image_t_s, t0_s: float,
                 time_bin_s: float | None = None) -> tuple[float, float]:
    """``(z, mean)`` of ``location``'s coordinate, component and span recomputed on another fit's residuals
    (a refit's): what is left there; ``mean`` the component's mean [px] (an excess: the mean capped excess per
    observation). NaNs when that fit has no data in the span."""
    time_bin_s = TIME_BIN_S if time_bin_s is None else time_bin_s  # at call time: rvio2_gtsam/options.py may rebind it
    image_t_s = np.asarray(image_t_s, dtype=float)
    if location.coordinate in COORDINATES:
        groups, _ = _camera_groups(fit, camera, image_t_s, t0_s, time_bin_s) \
            if camera is not None and len(fit.landmarks.d2) else ([], None)
    else:
        groups, _ = _aiding_groups(fit, t0_s, time_bin_s)
    g = next((g for g in groups if g.coordinate == location.coordinate and g.component == location.component), None)
    if g is None:
        return float("nan"), float("nan")
    if location.coordinate == "field":
        x = _observations(fit, camera, image_t_s, t0_s)[3]["field"]
        u0, u1, v0, v1 = location.where
        inside = (x[:, 0] >= u0) & (x[:, 0] < u1) & (x[:, 1] >= v0) & (x[:, 1] < v1) & (g.bins >= 0)
    else:
        lo, hi = location.where
        x = _coordinate_values(fit, camera, image_t_s, t0_s, location.coordinate)
        inside = (x >= lo) & (x <= hi) & (g.bins >= 0)
    n_cl = int(g.cluster.max(initial=-1)) + 1
    inside &= np.isfinite(g.y)
    z, n, ng, _ = _self_normalized(g.y, g.cluster, np.where(inside, 0, -1), 1, max(n_cl, 1))
    if n[0] < MIN_OBSERVATIONS or ng[0] < MIN_LANDMARKS:
        return float("nan"), float("nan")
    return float(z[0]), float(np.mean(g.y[inside]))


def _coordinate_values(fit, camera, image_t_s, t0_s: float, name: str) -> np.ndarray:
    """Each unit's value of coordinate ``name``, in the order of its group (``_camera_groups``, ``_aiding_groups``)."""
    if name in COORDINATES:
        return _observations(fit, camera, image_t_s, t0_s)[3][name]
    rows = sorted((stamp, d2, dof) for (sensor, stamp), (d2, dof, _) in fit.aiding_nll.items() if sensor == name)
    a = np.array(rows, dtype=float).reshape(-1, 3)
    good = np.isfinite(a[:, 1]) & (a[:, 2] > 0)
    return a[good, 0] * 1e-9 - t0_s


def removed_share(mean_base: float, mean_refit: float) -> float:
    """How much of a location's structure a refit removes: ``1 − m_refit² / m_base²`` with ``m`` the span's mean
    component (its size; ``z`` would not do: self-normalized, it saturates near √landmarks for a strong
    structure), either sign counted (a refit that over-corrects to the opposite residual of the same size
    removes none of it), clipped to [0, 1]; NaN when the refit has no data there."""
    if not (np.isfinite(mean_base) and np.isfinite(mean_refit)) or mean_base == 0:
        return float("nan")
    return float(np.clip(1.0 - (mean_refit / mean_base) ** 2, 0.0, 1.0))


def removes(fit: FitRecord, location: Location, camera, image_t_s, t0_s: float,
            left: "MisfitLocation") -> tuple[bool, float]:
    """``(removed, share)``: whether ``fit`` (a refit) removes ``location`` (the base fit's): none of the refit's
    own locations (``left``, :func:`locate` of the refit) lies on the same coordinate and component overlapping
    its span with the same sign — so that a refit "removes" a structure exactly when a diagnosis of the model
    holding that effect would no longer find it — and :func:`removed_share` of it (the size left at the base's
    span). ``(False, NaN)`` when the refit has no data there."""
    z, mean = statistic_at(fit, location, camera, image_t_s, t0_s)
    if not np.isfinite(z):
        return False, float("nan")
    return not any(overlaps(x, location) for x in left.locations), removed_share(location.size, mean)


def overlaps(a: Location, b: Location) -> bool:
    """Two locations of one coordinate and component whose spans overlap, with the same sign."""
    if a.coordinate != b.coordinate or a.component != b.component or np.sign(a.z) != np.sign(b.z):
        return False
    if a.coordinate == "field":
        return a.where == b.where
    return a.where[0] <= b.where[1] and b.where[0] <= a.where[1]


PEAK_WINDOWS_S = (1.0, 2.0, 3.0)  # window widths of excess_peak [s]
PEAK_PERMUTATIONS = 2000  # excess_peak's permutations (seeded: the same answer every run)


def excess_peak(fit: FitRecord, image_t_s, t0_s: float) -> dict | None:
    """Where in time the fit's excess χ² (``Σ (d² − dof)`` over the landmarks, by the time each was processed)
    is most concentrated: the window of ``PEAK_WINDOWS_S`` holding the largest share of it, how many of its
    landmarks carry half of that, and the permutation p of so large a share anywhere (the landmarks' excesses
    shuffled over their times: exact under exchangeability, whatever the tails). A description, not a
    location: on real data a few landmarks with an enormous χ² can carry most of the excess (real V1_01: 78 %
    in 3 s of the takeoff, half of it in 3 landmarks, permutation p ≈ 0.04), which no test calibrated for the
    whole family can call a structure. None without an excess beyond chance."""
    L = fit.landmarks
    d2, dof = np.asarray(L.d2, float), np.asarray(L.dof, float)
    good = np.isfinite(d2) & (dof > 0)
    t_img = np.asarray(image_t_s, float)
    if good.sum() < MIN_LANDMARKS or not len(t_img):
        return None
    x = (d2 - dof)[good]
    total = float(x.sum())
    if not total > 4.0 * math.sqrt(2.0 * float(dof[good].sum())):
        return None
    t = t_img[np.asarray(L.step, int)[good]] - t0_s
    layouts = []
    for w in PEAK_WINDOWS_S:
        edges = np.arange(np.floor(t.min()), t.max() + w, w)
        if len(edges) < 3:
            continue
        layouts.append((w, edges, np.clip(np.searchsorted(edges, t, side="right") - 1, 0, len(edges) - 2)))
    if not layouts:
        return None

    def best(values):
        out = (-math.inf, None)
        for w, edges, b in layouts:
            s = np.bincount(b, weights=values, minlength=len(edges) - 1) / total
            k = int(np.argmax(s))
            if s[k] > out[0]:
                out = (float(s[k]), (w, edges, b, k))
        return out

    share, (w, edges, b, k) = best(x)
    rng = np.random.default_rng(0)
    exceed = sum(best(rng.permutation(x))[0] >= share for _ in range(PEAK_PERMUTATIONS))
    inside = np.sort(x[b == k])[::-1]
    carried = int(np.searchsorted(np.cumsum(inside), 0.5 * inside.sum()) + 1) if inside.sum() > 0 else 0
    return {"where": [float(edges[k]), float(edges[k + 1])], "unit": "s", "share": share,
            "landmarks": int((b == k).sum()), "of": int(len(x)), "half_carried_by": carried,
            "p_permutation": float((exceed + 1) / (PEAK_PERMUTATIONS + 1)), "permutations": PEAK_PERMUTATIONS}


def peak_words(peak: dict, threshold: float) -> str:
    """``excess_peak`` in words, saying whether it is a structure (its permutation p below ``threshold``)."""
    lo, hi = peak["where"]
    sig = peak["p_permutation"] < threshold
    n = peak["half_carried_by"]
    return (f"the excess χ² peaks at {lo:.3g}–{hi:.3g} s ({100 * peak['share']:.0f} % of it in {peak['landmarks']} of "
            f"{peak['of']} landmarks, half of that in {n} landmark{'s' if n != 1 else ''}; permutation p = "
            f"{peak['p_permutation']:.2g}" + (")" if sig else ": not significant at the diagnosis's level)"))
