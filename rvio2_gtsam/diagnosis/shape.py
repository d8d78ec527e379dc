"""The shape of what is missing: a smooth correction along the coordinate where the misfit lives.

For the base fit's most significant location (misfit_location) of a residual component ``y`` (radial,
along the motion, …) along its coordinate ``x`` (radius, time, image speed, …), fit ``y ≈ Δ(x)`` with
``Δ`` a cubic B-spline (``KNOTS`` interior knots at the quantiles of ``x``, a small second-difference
penalty ``PENALTY`` relative to the data's information), by least squares over every observation, its
covariance clustered by landmark (the sandwich ``A⁻¹ (Σ_l X_lᵀ e_l e_lᵀ X_l) A⁻¹``: the observations of
one track are correlated). It reports the fitted shape ±1σ, how much of the location's structure
``y − Δ(x)`` no longer has (``removes``, misfit_location.removed_share of the span's mean), and over the
span where ``|Δ|`` exceeds 2σ the power law ``|Δ| ∝ x^k`` that fits it (``k`` ± 1σ, least squares in
log–log): the form of the effect to write ("the misfit is removed by a radial correction that grows like
r⁶ beyond 350 px").

It is **evidence, never a verdict's effect**: the correction is fitted to the residuals, which the
landmarks' triangulation attenuates (a residual-level fit, not a refit of the filter with a new
parameter), so its size is a lower bound and its shape is what to model, not a calibration.
"""
from __future__ import annotations

import math

import numpy as np

KNOTS = 8  # interior knots of the cubic B-spline, at the quantiles of the coordinate
PENALTY = 1e-3  # second-difference penalty, relative to the mean diagonal of XᵀX
GRID = 120  # points at which the shape is reported
MIN_OBSERVATIONS = 200  # fewer: no shape


def _design(x: np.ndarray, knots: np.ndarray, k: int = 3) -> np.ndarray:
    from scipy.interpolate import BSpline

    t = np.r_[[knots[0]] * (k + 1), knots[1:-1], [knots[-1]] * (k + 1)]
    xx = np.clip(x, knots[0], knots[-1])
    return BSpline.design_matrix(xx, t, k).toarray()


def fit_shape(x: np.ndarray, y: np.ndarray, cluster: np.ndarray, span: tuple[float, float] | None = None) -> dict | None:
    """``Δ(x)`` ±1σ (module docstring): ``{"x", "delta", "sigma", "beta", "cov", "knots", "power", "power_sigma",
    "power_span"}``; None with fewer than ``MIN_OBSERVATIONS`` finite points."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y, cluster = np.asarray(x, float)[ok], np.asarray(y, float)[ok], np.asarray(cluster)[ok]
    if len(x) < MIN_OBSERVATIONS:
        return None
    lo, hi = np.quantile(x, [0.001, 0.999])
    if not hi > lo:
        return None
    knots = np.unique(np.r_[lo, np.quantile(x[(x > lo) & (x < hi)], np.linspace(0, 1, KNOTS + 2)[1:-1]), hi])
    X = _design(x, knots)
    n = X.shape[1]
    A = X.T @ X
    D = np.diff(np.eye(n), 2, axis=0)
    A_pen = A + PENALTY * float(np.mean(np.diag(A))) * (D.T @ D)
    Ai = np.linalg.pinv(A_pen, hermitian=True)
    beta = Ai @ (X.T @ y)
    e = y - X @ beta
    _, g = np.unique(cluster, return_inverse=True)
    S = np.zeros((len(np.unique(g)), n))
    np.add.at(S, g, X * e[:, None])
    G = S.shape[0]
    meat = S.T @ S * (G / max(G - 1, 1))
    cov = Ai @ meat @ Ai
    grid = np.linspace(lo, hi, GRID)
    Xg = _design(grid, knots)
    delta = Xg @ beta
    sigma = np.sqrt(np.clip(np.einsum("ij,jk,ik->i", Xg, cov, Xg), 0.0, None))
    out = {"x": grid, "delta": delta, "sigma": sigma, "beta": beta, "cov": cov, "knots": knots,
           "power": float("nan"), "power_sigma": float("nan"), "power_span": None}
    big = (np.abs(delta) > 2.0 * sigma) & (grid > 0)
    if span is not None:
        big &= (grid >= span[0]) & (grid <= span[1])
    if big.sum() >= 5 and np.all(np.sign(delta[big]) == np.sign(delta[big][0])):
        lx, ly = np.log(grid[big]), np.log(np.abs(delta[big]))
        w = (np.abs(delta[big]) / sigma[big]) ** 2  # weights: (|Δ|/σ)², the variance of log|Δ| being (σ/|Δ|)²
        Xp = np.c_[np.ones_like(lx), lx]
        Wp = Xp * w[:, None]
        try:
            c = np.linalg.solve(Xp.T @ Wp, Wp.T @ ly)
            cc = np.linalg.inv(Xp.T @ Wp)
            out.update(power=float(c[1]), power_sigma=float(math.sqrt(max(cc[1, 1], 0.0))),
                       power_span=[float(grid[big].min()), float(grid[big].max())])
        except np.linalg.LinAlgError:
            pass
    return out


def predict(shape: dict, x: np.ndarray) -> np.ndarray:
    """``Δ(x)`` of a fitted shape."""
    return _design(np.asarray(x, float), shape["knots"]) @ shape["beta"]


def missing_shape(fit, location, camera, image_t_s, t0_s: float) -> dict | None:
    """The shape along ``location``'s coordinate of its residual component on ``fit`` (the base fit), with the
    share of the location's structure it removes; None for an excess location, the field or too few data."""
    from . import misfit_location as ml

    if location is None or location.component == "excess" or location.coordinate not in ml.COORDINATES \
            or location.coordinate == "field":
        return None
    ok, lm, r, coords, comp = ml._observations(fit, camera, np.asarray(image_t_s, float), t0_s)
    x, y = coords[location.coordinate], comp[location.component]
    sel = ok & np.isfinite(x) & np.isfinite(y)
    shape = fit_shape(x[sel], y[sel], lm[sel], tuple(location.where))
    if shape is None:
        return None
    inside = sel & (x >= location.where[0]) & (x <= location.where[1])
    left = y[inside] - predict(shape, x[inside])
    before = float(np.mean(y[inside])) if inside.any() else float("nan")
    shape.update(coordinate=location.coordinate, component=location.component, unit=location.unit,
                 where=list(location.where), removes=ml.removed_share(before, float(np.mean(left)) if inside.any()
                                                                      else float("nan")))
    # the binned data the figure draws with it (mean ±1 se, clustered by landmark)
    from .residuals import binned_mean

    edges = np.linspace(shape["x"][0], shape["x"][-1], 17)
    bx, bm, bse, bn = binned_mean(x[sel], y[sel], edges, groups=lm[sel])
    shape.update(bins={"x": bx, "mean": bm, "se": bse, "n": bn})
    return shape


def shape_words(shape: dict) -> str:
    """The shape in words: where it is, how large, how it grows, how much of the structure it removes."""
    c = shape["component"]
    way = {"along": "along the motion", "across": "across the motion", "radial": "radial",
           "tangential": "tangential", "u": "in u", "v": "in v"}.get(c, c)
    names = {"radius": ("a radial correction" if c == "radial" else f"a correction {way} with the radius", "r"),
             "time": (f"a correction of the {c} residual in time", "t"),
             "speed": (f"a correction {c} the motion growing with the image speed", "v"),
             "angular_rate": (f"a correction {c} the motion with the angular rate", "ω"),
             "row": (f"a correction {way} with the image row", "row"),
             "track_age": (f"a correction {way} with a track's age", "age"),
             "parallax": ("a correction with the parallax", "p")}
    what, sym = names.get(shape["coordinate"], (f"a correction along {shape['coordinate']}", "x"))
    i = int(np.argmax(np.abs(shape["delta"])))
    peak = f"largest {shape['delta'][i]:+.2g} ± {shape['sigma'][i]:.1g} px at {shape['x'][i]:.3g} {shape['unit']}"
    grow = ""
    if np.isfinite(shape["power"]) and shape["power_span"]:
        lo, hi = shape["power_span"]
        grow = (f", growing like {sym}^{shape['power']:.1f} ± {shape['power_sigma']:.1f} over "
                f"{lo:.3g}–{hi:.3g} {shape['unit']}")
    rem = "" if not np.isfinite(shape["removes"]) else f"; it removes {100 * shape['removes']:.0f} % of the structure there"
    return (f"the misfit is removed by {what} ({peak}{grow}){rem}: the form of the effect to model "
            f"(fitted to the residuals, which the triangulation attenuates: its size is a lower bound)")


def as_json(shape: dict | None) -> dict | None:
    if shape is None:
        return None

    def f(v):
        v = float(v)
        return v if math.isfinite(v) else None

    return {"coordinate": shape["coordinate"], "component": shape["component"], "unit": shape["unit"],
            "where": shape["where"], "x": [f(v) for v in shape["x"]], "delta_px": [f(v) for v in shape["delta"]],
            "sigma_px": [f(v) for v in shape["sigma"]], "removes": f(shape["removes"]), "power": f(shape["power"]),
            "power_sigma": f(shape["power_sigma"]), "power_span": shape["power_span"], "words": shape_words(shape)}


def shape_figure(shape: dict, path) -> str:
    """``misfit_shape.png``: the residual component along the coordinate (binned mean ±1 se) and the fitted
    correction ±1σ, the location's span shaded."""
    from pathlib import Path

    from .figures import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    b = shape["bins"]
    ax.errorbar(b["x"], b["mean"], yerr=b["se"], fmt="o", color="tab:blue", ms=4, label="residual (binned mean ±1 se)")
    ax.plot(shape["x"], shape["delta"], color="tab:red", lw=1.5, label="fitted correction Δ (cubic B-spline)")
    ax.fill_between(shape["x"], shape["delta"] - shape["sigma"], shape["delta"] + shape["sigma"], color="tab:red",
                    alpha=0.2, lw=0, label="±1σ (clustered by landmark)")
    ax.axvspan(*shape["where"], color="0.85", zorder=0, label="where the misfit lives")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel(f"{shape['coordinate'].replace('_', ' ')} [{shape['unit']}]")
    ax.set_ylabel(f"{shape['component']} residual [px]")
    ax.set_title("What shape has what is missing? The residual where the misfit lives, and a smooth correction",
                 fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
    return Path(path).name
