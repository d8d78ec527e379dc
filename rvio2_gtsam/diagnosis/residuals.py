"""Residual analysis of a fit (recorded by :mod:`.recording`), and its figures.

Camera residuals are the per-observation pixel residuals ``ẑ − z`` of every landmark the filter
processed (accepted by its χ² gate or not), at the filter's predicted window with ``λ``
triangulated at those poses (see recording.py). Against the quantities physical effects act
through:

- the image (mean residual vector per image cell: ``residual_field.png``);
- the image row: the *apparent time offset* per row band, ``τ = −Σ (r·v) / Σ |v|²`` (r the
  residual, v the feature's measured image velocity): a time offset t_d makes ``r ≈ −v t_d``
  (τ ≈ t_d at every row), a rolling shutter ``r ≈ −v (row/H) t_r`` (τ growing linearly from 0 at
  the top to t_r at the bottom) (``residual_vs_row.png``). The triangulation attenuates τ, and
  more at the top and bottom rows (shorter tracks: on 30 s of handheld data with a pure 10 ms time
  offset τ is 1.4 ms mid-image, 0.4 ms at the top, 0.75 ms at the bottom), so the shape of the
  "before" curve does not tell the two apart; the figure therefore also draws the refits with
  either effect (``row_fits``): what is left after the time offset is removed is the part only a
  rolling shutter produces;
- the distance from the principal point: the radial component (focal length, distortion:
  ``residual_vs_radius.png``);
- the image speed: the component along the image motion (``residual_vs_speed.png``).

Each landmark's triangulation absorbs what one 3-D point can explain (most of a constant shift
along a track), so these are what is *left*: the signatures are attenuated, not removed. The
regression ``r·v = −(τ₀ + τ₁ row/H) |v|²`` gives an apparent time offset ``τ₀`` and readout ``τ₁``.

IMU residuals: the whitened IMU term of each step at the updated state (rotation, position,
velocity rows) against the mean measured angular rate and specific force per axis
(``imu_residuals.png``): IMU intrinsics and g-sensitivity grow with those.

Every figure's title is the one question it answers; every binned mean carries ±1 standard error
(camera: clustered by landmark, ``cluster_se``, since the observations of one track are
correlated; IMU: per step) and bins with fewer than ``MIN_BIN`` observations are not drawn;
one colour per fit throughout (``COLORS``). ``chi2_per_term.png`` draws each measurement term's
χ²/dof per second against the 95 % range of its dof, camera and (with a position sensor)
position; it has no IMU panel, because a filter's IMU residual at the updated state is ≈ 0 by
construction.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import timebase
from .figures import log_axis, pyplot, save_figure
from .recording import FitRecord

OUTLIER_PX = 25.0  # observations with a larger residual are left out of the averages (bad tracks)
MIN_BIN = 20  # observations a bin of a binned camera curve needs to be drawn
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")  # one per fit, every figure


def _obs(fit: FitRecord, with_landmark: bool = False):
    L = fit.landmarks
    r = L.residual_px
    ok = np.all(np.isfinite(r), axis=1) & (np.linalg.norm(r, axis=1) < OUTLIER_PX)
    out = (L.uv[ok], r[ok], L.velocity_px_s[ok])
    return (*out, np.asarray(L.landmark)[ok]) if with_landmark else out


def signature(fit: FitRecord, camera) -> dict:
    """Summary numbers of the camera residuals: RMS, apparent time offset and readout (s), the
    radial slope (px per px of radius) and the mean residual (px)."""
    uv, r, v = _obs(fit)
    out = {"observations": int(len(r)), "rms_px": float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")}
    if len(r) < 10:
        return out
    y = np.sum(r * v, axis=1)
    s2 = np.sum(v * v, axis=1)
    X = np.c_[s2, s2 * uv[:, 1] / camera.height]
    coef, *_ = np.linalg.lstsq(X, -y, rcond=None)
    t0, = np.linalg.lstsq(s2[:, None], -y, rcond=None)[0]
    c = np.array([camera.cu, camera.cv])
    d = uv - c
    rad = np.linalg.norm(d, axis=1)
    e = d / np.maximum(rad, 1e-9)[:, None]
    radial = np.sum(r * e, axis=1)
    k, *_ = np.linalg.lstsq(rad[:, None], radial, rcond=None)
    out.update({"apparent_time_offset_s": float(t0), "apparent_t_d_s": float(coef[0]),
                "apparent_readout_s": float(coef[1]), "radial_px_per_px": float(k[0]),
                "mean_residual_px": r.mean(0).tolist()})
    return out


def cluster_se(y: np.ndarray, groups: np.ndarray | None = None) -> float:
    """Standard error of ``mean(y)``; with ``groups`` (e.g. the landmark of each observation: the
    observations of one track are correlated) the cluster-robust one,
    ``√(G/(G−1) Σ_g (Σ_{i∈g} (y_i − ȳ))²) / n``."""
    y = np.asarray(y, dtype=float)
    n = len(y)
    if n < 2:
        return float("nan")
    if groups is None:
        return float(np.std(y, ddof=1) / np.sqrt(n))
    _, g = np.unique(groups, return_inverse=True)
    G = int(g.max()) + 1
    if G < 2:
        return float("nan")
    s = np.bincount(g, weights=y - y.mean(), minlength=G)
    return float(np.sqrt(G / (G - 1) * np.sum(s ** 2)) / n)


def binned_mean(x, y, edges, groups=None, min_count: int | None = None, func=None):
    """Per bin of ``x`` (``edges``) with at least ``min_count`` points: the median ``x``, the mean of ``y``
    (``func(sel)`` instead, a scalar, when given), its standard error (``cluster_se``; NaN with ``func``) and
    the count. Returns four arrays."""
    min_count = MIN_BIN if min_count is None else min_count  # at call time: rvio2_gtsam/options.py may rebind it
    x, y = np.asarray(x, float), np.asarray(y, float)
    idx = np.digitize(x, edges) - 1
    xs, ms, ses, ns = [], [], [], []
    for b in range(len(edges) - 1):
        sel = idx == b
        if b == len(edges) - 2:
            sel |= x == edges[-1]  # the last bin is closed
        n = int(sel.sum())
        if n < min_count:
            continue
        xs.append(float(np.median(x[sel])))
        if func is None:
            ms.append(float(np.mean(y[sel])))
            ses.append(cluster_se(y[sel], None if groups is None else np.asarray(groups)[sel]))
        else:
            ms.append(float(func(sel)))
            ses.append(float("nan"))
        ns.append(n)
    return np.array(xs), np.array(ms), np.array(ses), np.array(ns, dtype=int)


def apparent_tau_by_row(fit: FitRecord, H: float, bands: int = 10, min_count: int | None = None):
    """The apparent time offset ``τ = −Σ(r·v)/Σ|v|²`` [s] per image-row band: ``(row, τ, se, n)``;
    the standard error by a landmark-clustered linearization of the ratio."""
    min_count = MIN_BIN if min_count is None else min_count  # at call time: rvio2_gtsam/options.py may rebind it
    uv, r, v, lm = _obs(fit, with_landmark=True)
    edges = np.linspace(0, H, bands + 1)
    idx = np.clip(np.digitize(uv[:, 1], edges) - 1, 0, bands - 1)
    rows, taus, ses, ns = [], [], [], []
    rv = np.sum(r * v, axis=1)
    s2 = np.sum(v * v, axis=1)
    for b in range(bands):
        sel = idx == b
        n = int(sel.sum())
        if n < min_count or s2[sel].sum() <= 0:
            continue
        tau = -rv[sel].sum() / s2[sel].sum()
        # τ = −Σa/Σb: linearized, each observation contributes (a_i + τ b_i)/Σb·n to the mean of n terms
        z = (rv[sel] + tau * s2[sel]) / s2[sel].mean()
        rows.append(0.5 * (edges[b] + edges[b + 1]))
        taus.append(tau)
        ses.append(cluster_se(z, lm[sel]))
        ns.append(n)
    return np.array(rows), np.array(taus), np.array(ses), np.array(ns, dtype=int)


def _errorbar(ax, x, m, se, color, label, fmt="o-", **kw):
    if len(x) == 0:
        return
    ax.errorbar(x, m, yerr=np.where(np.isfinite(se), se, 0.0), fmt=fmt, color=color, ms=4, lw=1.2, capsize=2,
                label=label, **kw)


def _components_figure(fits, labels, split, names, xlabel, question, path, quantile_bins=False) -> str:
    """Residuals split along/across a direction, binned against a scalar, per fit (one colour each):
    ``split(uv, r, v)`` gives (scalar x, direction (N,2), bin edges). Left: the mean of each component
    (±1 standard error, landmark-clustered); right: the RMS per coordinate, with the bin counts."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    counts = []
    for i, lab in enumerate(labels):
        uv, r, v, lm = _obs(fits[lab], with_landmark=True)
        if len(r) < MIN_BIN:
            continue
        x, d, edges = split(uv, r, v)
        col = COLORS[i % len(COLORS)]
        e = d / np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
        along = np.sum(r * e, axis=1)
        across = e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0]
        xs, m, se, n = binned_mean(x, along, edges, lm)
        _errorbar(ax[0], xs, m, se, col, f"{lab}: {names[0]}")
        xs, m, se, _ = binned_mean(x, across, edges, lm)
        _errorbar(ax[0], xs, m, se, col, f"{lab}: {names[1]}", fmt="x--", alpha=0.8)
        rms = lambda sel: np.sqrt(np.mean(r[sel] ** 2))  # noqa: E731
        xs, m, _, n = binned_mean(x, along, edges, func=rms)
        ax[1].plot(xs, m, "o-", color=col, ms=4, label=lab)
        counts.append(n)
    if counts:
        lo, hi = min(int(c.min()) for c in counts if len(c)), max(int(c.max()) for c in counts if len(c))
        what = "equal-count bins" if quantile_bins else "bins"
        ax[1].set_title(f"{what} of {lo}–{hi} observations (≥ {MIN_BIN} drawn)", fontsize=8)
    ax[0].axhline(0, color="k", lw=0.5)
    ax[0].set_ylabel("mean residual component [px]\n(±1 standard error)")
    ax[1].set_ylabel("RMS residual per coordinate [px]")
    for a in ax:
        a.set_xlabel(xlabel)
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.suptitle(question, fontsize=10)
    save_figure(fig, path)
    return Path(path).name


def residual_field_figure(fits, labels, camera, path, nx: int = 16, ny: int = 10, min_count: int = 5) -> str:
    """The mean residual vector per image cell, one panel per fit; arrows on one scale across panels,
    colour = the length of the mean vector [px] (colour bar), cells with < ``min_count`` observations left
    out."""
    plt = pyplot()
    from matplotlib.colors import Normalize

    W, H = camera.width, camera.height
    cells = {}
    for lab in labels:
        uv, r, _ = _obs(fits[lab])
        ix = np.clip((uv[:, 0] / W * nx).astype(int), 0, nx - 1)
        iy = np.clip((uv[:, 1] / H * ny).astype(int), 0, ny - 1)
        X, Y, U, V = [], [], [], []
        for i in range(nx):
            for j in range(ny):
                sel = (ix == i) & (iy == j)
                if sel.sum() >= min_count:
                    m = r[sel].mean(0)
                    X.append((i + 0.5) * W / nx)
                    Y.append((j + 0.5) * H / ny)
                    U.append(m[0])
                    V.append(m[1])
        rms = float(np.sqrt(np.mean(r ** 2))) if len(r) else float("nan")
        cells[lab] = (np.array(X), np.array(Y), np.array(U), np.array(V), rms)
    mags = np.concatenate([np.hypot(c[2], c[3]) for c in cells.values()]) if cells else np.zeros(0)
    vmax = float(np.percentile(mags, 99)) if mags.size else 1.0
    vmax = vmax if vmax > 0 else 1.0
    cell = min(W / nx, H / ny)
    scale = 0.9 * cell / vmax  # the 99th-percentile arrow is 0.9 cell long, in every panel
    norm = Normalize(0.0, vmax)
    n = len(labels)
    fig, axes = plt.subplots(1, n, figsize=(6.0 * n + 1.2, 4.4), squeeze=False, layout="constrained")
    q = None
    for ax, lab in zip(axes[0], labels):
        X, Y, U, V, rms = cells[lab]
        if len(X):
            q = ax.quiver(X, Y, U, V, np.hypot(U, V), angles="xy", scale_units="xy", scale=1.0 / scale,
                          cmap="viridis", norm=norm, width=0.005)
        ax.plot(camera.cu, camera.cv, "r+", ms=10)
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{lab}: RMS of all residuals {rms:.2f} px", fontsize=9)
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
    if q is not None:
        cb = fig.colorbar(q, ax=list(axes[0]), shrink=0.85, pad=0.02)
        cb.set_label(f"length of the mean residual per cell [px]\n(one arrow scale in every panel: "
                     f"{vmax:.2g} px = 0.9 cell)", fontsize=8)
    fig.suptitle("Where in the image is the camera residual systematic? (mean ẑ − z per cell; + principal point)",
                 fontsize=10)
    return save_figure(fig, path, tight=False)


def residual_vs_row_figure(fits: dict, camera, path) -> str:
    """The apparent time offset per image-row band for each fit in ``fits`` (the base and, when the
    diagnosis has them, the refits with ``time_offset`` and ``rolling_shutter``), ±1 standard error."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 4.4))
    for i, (lab, f) in enumerate(fits.items()):
        row, tau, se, n = apparent_tau_by_row(f, camera.height)
        _errorbar(ax, row, 1e3 * tau, 1e3 * se, COLORS[i % len(COLORS)], lab)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("image row v [px] (0 = top, read out first)")
    ax.set_ylabel("apparent time offset −Σ(r·v)/Σ|v|² [ms]\n(±1 standard error)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Time offset or rolling shutter? Apparent time offset per image-row band", fontsize=10)
    save_figure(fig, path)
    return Path(path).name


RESIDUAL_FIGURES = ("residual_field", "residual_vs_row", "residual_vs_radius", "residual_vs_speed",
                    "imu_residuals", "innovations", "chi2_per_term")  # what figures() writes, in order


def figures(fits: dict[str, FitRecord], camera, out_dir: Path, prefix: str = "",
            row_fits: dict[str, FitRecord] | None = None, only=None) -> dict[str, str]:
    """Write the residual figures of each fit (``{label: fit}``, drawn side by side or in one colour
    each) under ``out_dir``; ``row_fits`` (default ``fits``): the fits of ``residual_vs_row.png``;
    ``only``: the names (of ``RESIDUAL_FIGURES``) to write, default all (the report renders them
    in parts on several processes). Returns ``{figure name: file name}``."""
    unknown = set(only or ()) - set(RESIDUAL_FIGURES)
    if unknown:
        raise ValueError(f"unknown residual figure(s) {sorted(unknown)} (known: {', '.join(RESIDUAL_FIGURES)})")
    want = set(RESIDUAL_FIGURES if only is None else only)
    plt = pyplot()
    out_dir = Path(out_dir)
    labels = list(fits)
    W, H = camera.width, camera.height
    files = {}

    # 1. residual field over the image
    if "residual_field" in want:
        files["residual_field"] = residual_field_figure(fits, labels, camera, out_dir / f"{prefix}residual_field.png")

    # 2. apparent time offset vs image row
    if "residual_vs_row" in want:
        files["residual_vs_row"] = residual_vs_row_figure(row_fits or fits, camera, out_dir / f"{prefix}residual_vs_row.png")

    # 3. radial residual vs radius
    if "residual_vs_radius" in want:
        rmax = float(np.hypot(max(camera.cu, W - camera.cu), max(camera.cv, H - camera.cv)))

        def by_radius(uv, r, v):
            d = uv - np.array([camera.cu, camera.cv])
            return np.linalg.norm(d, axis=1), d, np.linspace(0, rmax, 13)

        files["residual_vs_radius"] = _components_figure(
            fits, labels, by_radius, ("radial", "tangential"), "distance from the principal point [px]",
            "Focal length or distortion? Radial and tangential residual against the distance from the principal point",
            out_dir / f"{prefix}residual_vs_radius.png")

    # 4. along-flow residual vs image speed
    if "residual_vs_speed" in want:
        def by_speed(uv, r, v):
            s = np.linalg.norm(v, axis=1)
            return s, v, np.quantile(s, np.linspace(0, 1, 13)) if len(s) else None

        files["residual_vs_speed"] = _components_figure(
            fits, labels, by_speed, ("along the motion", "across"), "image speed of the feature [px/s] (bin median)",
            "Does the residual follow the image motion? Component along / across it against the image speed",
            out_dir / f"{prefix}residual_vs_speed.png", quantile_bins=True)

    # 5. IMU residuals vs angular rate and specific force, per axis
    if "imu_residuals" in want:
        fig, axes = plt.subplots(2, 3, figsize=(12, 6.0), sharey="row")
        for c, lab in enumerate(labels):
            imu = fits[lab].imu
            if len(imu.step) < 10:
                continue
            col = COLORS[c % len(COLORS)]
            for i in range(3):
                for row, (x, y) in enumerate(((imu.gyro[:, i], imu.residual[:, i]), (imu.accel[:, i], imu.residual[:, 6 + i]))):
                    edges = np.quantile(x, np.linspace(0, 1, 11))
                    xs, m, se, _ = binned_mean(x, y, edges, min_count=5)
                    _errorbar(axes[row, i], xs, m, se, col, lab)
        for i, a in enumerate("xyz"):
            axes[0, i].set_xlabel(f"angular rate ω_{a} [rad/s] (bin median)")
            axes[1, i].set_xlabel(f"specific force a_{a} [m/s²] (bin median)")
            for row in range(2):
                axes[row, i].axhline(0, color="k", lw=0.5)
                axes[row, i].legend(fontsize=7)
                axes[row, i].grid(alpha=0.3)
        axes[0, 0].set_ylabel("whitened IMU rotation residual [σ]\n(mean ±1 s.e., 10 equal-count bins)")
        axes[1, 0].set_ylabel("whitened IMU velocity residual [σ]\n(mean ±1 s.e., 10 equal-count bins)")
        fig.suptitle("Does the IMU residual grow with the angular rate or the specific force? (per IMU axis)", fontsize=10)
        files["imu_residuals"] = save_figure(fig, out_dir / f"{prefix}imu_residuals.png")

    # 6. innovations over time: χ²/dof of the landmarks processed per step, and the gated fraction
    if "innovations" in want:
        fig, ax = plt.subplots(1, 2, figsize=(11, 4.0))
        for c, lab in enumerate(labels):
            L = fits[lab].landmarks
            res = fits[lab].result
            if len(L.step) == 0:
                continue
            col = COLORS[c % len(COLORS)]
            steps = np.unique(L.step)
            ratio = np.array([L.d2[L.step == k].sum() / max(L.dof[L.step == k].sum(), 1) for k in steps])
            gated = np.array([np.mean(~L.accepted[L.step == k]) for k in steps])
            ts = timebase.step_seconds(steps, res)
            ax[0].semilogy(ts, ratio, ".", ms=3, color=col, label=lab)
            ax[1].plot(ts, _moving_mean(gated, 10), color=col, label=lab)
        ax[0].axhline(1.0, color="k", lw=0.6)
        ax[0].set_xlabel(timebase.label(res))
        ax[0].set_ylabel("χ²/dof of each step's landmarks\n(ungated; 1 = the noise model)")
        ax[1].set_xlabel(timebase.label(res))
        ax[1].set_ylabel("fraction of landmarks the 95 % gate\nrejects (10-step moving mean)")
        ax[1].axhline(0.05, color="k", lw=0.6, ls="--", label="5 %: expected under the model")
        for a in ax:
            a.legend(fontsize=7)
            a.grid(alpha=0.3)
        fig.suptitle("When does the model fail? Each step's landmark innovations over time", fontsize=10)
        files["innovations"] = save_figure(fig, out_dir / f"{prefix}innovations.png")

    # 7. χ²/dof per second of each measurement term against its two-sided 95 % bounds
    if "chi2_per_term" in want:
        files["chi2_per_term"] = _chi2_over_time(fits, labels, out_dir / f"{prefix}chi2_per_term.png")
    return files


def _moving_mean(x, n: int) -> np.ndarray:
    """Centred moving mean over ``n`` samples, averaging only the samples that exist at the ends."""
    x = np.asarray(x, dtype=float)
    k = np.ones(min(n, max(len(x), 1)))
    return np.convolve(x, k, mode="same") / np.convolve(np.ones_like(x), k, mode="same")


def _chi2_over_time(fits, labels, path) -> str:
    """Σd²/Σdof of each second's innovations (ungated) per measurement term: the camera landmarks
    and each aiding sensor the data set has (position, altimeter, …); the gray band is the two-sided 95 % range of
    χ²(dof)/dof for that second's dof. No IMU panel: in a filter the IMU term's residual at the updated
    state is ≈ 0 by construction (the new state absorbs it), which tests nothing."""
    from .. import chi2

    plt = pyplot()
    aiding = sorted({name for f in fits.values() for name, _ in f.aiding_nll})  # the aiding sensors' terms
    terms = ["camera"] + aiding
    fig, axes = plt.subplots(1, len(terms), figsize=(7.5 * len(terms), 4.0), squeeze=False)
    allv = {t: [] for t in terms}
    for c, lab in enumerate(labels):
        rec = fits[lab]
        col = COLORS[c % len(COLORS)]
        series = {}
        L = rec.landmarks
        if len(L.step):
            series["camera"] = (np.floor(timebase.step_seconds(L.step, rec.result)), L.d2, L.dof)
        for name in aiding:
            st = np.array(sorted(t for n, t in rec.aiding_nll if n == name), dtype=np.int64)
            if len(st):
                d2 = np.array([rec.aiding_nll[(name, k)][0] for k in st])
                dof = np.array([rec.aiding_nll[(name, k)][1] for k in st])
                series[name] = (np.floor(timebase.seconds(st, rec.result)), d2, dof)
        for j, term in enumerate(terms):
            if term not in series:
                continue
            sec, d2, dof = series[term]
            ts, ratio, lo, hi = [], [], [], []
            for b in np.unique(sec):
                sel = sec == b
                d = int(np.sum(dof[sel]))
                if d == 0:
                    continue
                ts.append(b + 0.5)
                ratio.append(float(np.sum(d2[sel])) / d)
                lo.append(chi2.ppf(0.025, d) / d)
                hi.append(chi2.ppf(0.975, d) / d)
            ax = axes[0, j]
            if c == 0:
                ax.fill_between(ts, lo, hi, color="0.55", alpha=0.45, lw=0, step="mid",
                                label="95 % range under the model")
            out = int(np.sum((np.array(ratio) < np.array(lo)) | (np.array(ratio) > np.array(hi))))
            ax.plot(ts, ratio, "o-", ms=3, color=col, label=f"{lab}: {out} of {len(ts)} s outside the range")
            allv[term] += ratio + lo + hi
    for j, term in enumerate(terms):
        ax = axes[0, j]
        ax.axhline(1.0, color="k", lw=0.5)
        v = np.asarray(allv[term], dtype=float)
        v = v[np.isfinite(v) & (v > 0)]
        if v.size and v.max() / v.min() > 5:
            log_axis(ax, "y", float(v.min()), float(v.max()))
        ax.set_xlabel(timebase.label(next(iter(fits.values())).result))
        ax.set_ylabel(f"{term} χ²/dof per second (ungated)")
        ax.set_title(f"{term} innovations; gray: 95 % range of χ²(dof)/dof for that second's dof", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle("Is each measurement term consistent with its noise model, second by second?", fontsize=10)
    save_figure(fig, path)
    return Path(path).name


def smoother_chi2_figure(terms: dict, path, bin_s: float = 1.0) -> str:
    """The oracle's residual analysis: each term's whitened χ²/dim per ``bin_s`` seconds (every
    factor scored at the last estimate in which all its variables were still in the window,
    smoother/oracle.py), with the two-sided 95% bounds of the bin's dimension. ``terms``: the
    smoother result's ``extra["chi2_terms"]`` (t_s, term, chi2, dim per factor)."""
    from .. import chi2

    plt = pyplot()
    t, kind, c, d = (np.asarray(terms[k]) for k in ("t_s", "term", "chi2", "dim"))
    names = [n for n in ("camera", "imu", "composition") if np.any(kind == n)]
    names += sorted(set(kind.tolist()) - set(names) - {"prior"}) + (["prior"] if np.any(kind == "prior") else [])
    fig, axes = plt.subplots(1, len(names), figsize=(4.0 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names):
        sel = kind == name
        b = np.floor(t[sel] / bin_s)
        ts, ratio, lo, hi = [], [], [], []
        for v in np.unique(b):
            m = b == v
            dim = int(d[sel][m].sum())
            if dim == 0:
                continue
            ts.append((v + 0.5) * bin_s)
            ratio.append(c[sel][m].sum() / dim)
            lo.append(chi2.ppf(0.025, dim) / dim)
            hi.append(chi2.ppf(0.975, dim) / dim)
        ax.plot(ts, ratio, "o-", ms=3)
        ax.fill_between(ts, lo, hi, alpha=0.2)
        ax.axhline(1.0, color="k", lw=0.5)
        ax.set_title(f"{name}: χ²/dim {c[sel].sum() / max(d[sel].sum(), 1):.3f} over {int(d[sel].sum())}", fontsize=8)
        ax.set_xlabel(timebase.label(terms.get("time_origin", "the first image")))
    axes[0, 0].set_ylabel(f"whitened χ²/dim per {bin_s:g} s\n(shaded: two-sided 95% bounds)")
    fig.suptitle("per term, dim = its rows; the variables that absorb part of a term's residual are "
                 "subtracted only for the whole graph (summary.json dof): an IMU factor meets as many new "
                 "variables as it has rows, so its χ²/dim sits far below 1", fontsize=7)
    save_figure(fig, path, rect=(0, 0, 1, 0.9))
    return Path(path).name
