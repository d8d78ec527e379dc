"""Residual analysis of a fit (recorded by :mod:`.recording`), and its figures.

Camera residuals are the per-observation pixel residuals ``ẑ − z`` of every landmark the filter
processed (accepted by its χ² gate or not), at the filter's predicted window with ``λ``
triangulated at those poses (see recording.py). Against the quantities physical effects act
through:

- the image (mean residual vector per image cell: ``residual_field.png``);
- the image row: the *apparent time offset* per row band, ``τ = −Σ (r·v) / Σ |v|²`` (r the
  residual, v the feature's measured image velocity): a time offset t_d makes ``r ≈ −v t_d``
  (τ ≈ t_d at every row), a rolling shutter ``r ≈ −v (row/H) t_r`` (τ growing linearly from 0 at
  the top to t_r at the bottom) (``residual_vs_row.png``);
- the distance from the principal point: the radial component (focal length, distortion:
  ``residual_vs_radius.png``);
- the image speed: the component along the image motion (``residual_vs_speed.png``).

Each landmark's triangulation absorbs what one 3-D point can explain (most of a constant shift
along a track), so these are what is *left*: the signatures are attenuated, not removed. The
regression ``r·v = −(τ₀ + τ₁ row/H) |v|²`` gives an apparent time offset ``τ₀`` and readout ``τ₁``.

IMU residuals: the whitened IMU term of each step at the updated state (rotation, position,
velocity rows) against the mean measured angular rate and specific force per axis
(``imu_residuals.png``): IMU intrinsics and g-sensitivity grow with those.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .figures import pyplot, save_figure
from .recording import FitRecord

OUTLIER_PX = 25.0  # observations with a larger residual are left out of the averages (bad tracks)


def _obs(fit: FitRecord):
    L = fit.landmarks
    r = L.residual_px
    ok = np.all(np.isfinite(r), axis=1) & (np.linalg.norm(r, axis=1) < OUTLIER_PX)
    return L.uv[ok], r[ok], L.velocity_px_s[ok]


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


def _binned(x, y, edges, stat=np.median, min_count=20):
    idx = np.digitize(x, edges) - 1
    centers, vals, counts = [], [], []
    for b in range(len(edges) - 1):
        sel = idx == b
        if sel.sum() >= min_count:
            centers.append(0.5 * (edges[b] + edges[b + 1]))
            vals.append(stat(y[sel]))
            counts.append(int(sel.sum()))
    return np.array(centers), np.array(vals), np.array(counts)


def _apparent_tau(r, v, sel):
    y = np.sum(r[sel] * v[sel], axis=1)
    s2 = np.sum(v[sel] ** 2, axis=1)
    return -y.sum() / max(s2.sum(), 1e-12)


def _components_figure(fits, labels, split, names, xlabel, title, path) -> str:
    """Residuals split along/across a direction, binned against a scalar, per fit: ``split(uv, r,
    v)`` gives (scalar x, direction (N,2), bin edges). Left: mean components; right: RMS."""
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for lab in labels:
        uv, r, v = _obs(fits[lab])
        x, d, edges = split(uv, r, v)
        if len(x) == 0:
            continue
        e = d / np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
        along = np.sum(r * e, axis=1)
        across = e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0]
        c, m, _ = _binned(x, along, edges, np.mean)
        ax[0].plot(c, m, "o-", label=f"{lab} {names[0]}")
        c, m, _ = _binned(x, across, edges, np.mean)
        ax[0].plot(c, m, "x--", label=f"{lab} {names[1]}")
        c, m, _ = _binned(x, np.linalg.norm(r, axis=1), edges, lambda a: np.sqrt(np.mean(a**2) / 2))
        ax[1].plot(c, m, "o-", label=lab)
    ax[0].axhline(0, color="k", lw=0.5)
    ax[0].set_ylabel("mean residual component [px]")
    ax[0].set_title(title, fontsize=8)
    ax[1].set_ylabel("RMS residual per coordinate [px]")
    for a in ax:
        a.set_xlabel(xlabel)
        a.legend(fontsize=7)
    save_figure(fig, path)
    return Path(path).name


def figures(fits: dict[str, FitRecord], camera, out_dir: Path, prefix: str = "") -> dict[str, str]:
    """Write the residual figures of each fit (``{label: fit}``, drawn side by side) under
    ``out_dir``; returns ``{figure name: file name}``."""
    plt = pyplot()
    out_dir = Path(out_dir)
    labels = list(fits)
    n = len(labels)
    W, H = camera.width, camera.height
    files = {}

    # 1. residual field over the image
    fig, axes = plt.subplots(1, n, figsize=(6.0 * n, 4.4), squeeze=False)
    nx, ny = 16, 10
    for ax, lab in zip(axes[0], labels):
        uv, r, _ = _obs(fits[lab])
        ix = np.clip((uv[:, 0] / W * nx).astype(int), 0, nx - 1)
        iy = np.clip((uv[:, 1] / H * ny).astype(int), 0, ny - 1)
        X, Y, U, V, C = [], [], [], [], []
        for i in range(nx):
            for j in range(ny):
                sel = (ix == i) & (iy == j)
                if sel.sum() >= 5:
                    X.append((i + 0.5) * W / nx)
                    Y.append((j + 0.5) * H / ny)
                    m = r[sel].mean(0)
                    U.append(m[0])
                    V.append(m[1])
                    C.append(sel.sum())
        if X:
            q = ax.quiver(X, Y, U, V, C, angles="xy", scale_units="xy", scale=1.0 / 40.0, cmap="viridis", width=0.004)
            ax.quiverkey(q, 0.97, -0.16, 1.0, "1 px (arrows ×40)", labelpos="W", fontproperties={"size": 7})
        ax.plot(camera.cu, camera.cv, "r+", ms=10)
        ax.set_xlim(0, W)
        ax.set_ylim(H, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{lab}: mean residual ẑ − z per cell, RMS {np.sqrt(np.mean(r**2)) if len(r) else np.nan:.2f} px",
                     fontsize=8)
        ax.set_xlabel("u [px]")
        ax.set_ylabel("v [px]")
    files["residual_field"] = save_figure(fig, out_dir / f"{prefix}residual_field.png")

    # 2. apparent time offset vs image row
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    edges = np.linspace(0, H, 11)
    for lab in labels:
        uv, r, v = _obs(fits[lab])
        idx = np.digitize(uv[:, 1], edges) - 1
        cs, taus, rms = [], [], []
        for b in range(len(edges) - 1):
            sel = idx == b
            if sel.sum() >= 20:
                cs.append(0.5 * (edges[b] + edges[b + 1]))
                taus.append(1e3 * _apparent_tau(r, v, sel))
                rms.append(np.sqrt(np.mean(r[sel] ** 2)))
        ax[0].plot(cs, taus, "o-", label=lab)
        ax[1].plot(cs, rms, "o-", label=lab)
    ax[0].axhline(0, color="k", lw=0.5)
    ax[0].set_xlabel("image row v [px] (0 = top)")
    ax[0].set_ylabel("apparent time offset −Σ(r·v)/Σ|v|² [ms]")
    ax[0].set_title("time offset: flat; rolling shutter: grows with the row", fontsize=8)
    ax[1].set_xlabel("image row v [px]")
    ax[1].set_ylabel("RMS residual per coordinate [px]")
    for a in ax:
        a.legend(fontsize=7)
    files["residual_vs_row"] = save_figure(fig, out_dir / f"{prefix}residual_vs_row.png")

    # 3. radial residual vs radius
    rmax = float(np.hypot(max(camera.cu, W - camera.cu), max(camera.cv, H - camera.cv)))

    def by_radius(uv, r, v):
        d = uv - np.array([camera.cu, camera.cv])
        return np.linalg.norm(d, axis=1), d, np.linspace(0, rmax, 13)

    files["residual_vs_radius"] = _components_figure(
        fits, labels, by_radius, ("radial", "tangential"), "distance from the principal point [px]",
        "focal length / distortion: radial residual grows with the radius", out_dir / f"{prefix}residual_vs_radius.png")

    # 4. along-flow residual vs image speed
    def by_speed(uv, r, v):
        s = np.linalg.norm(v, axis=1)
        return s, v, np.quantile(s, np.linspace(0, 1, 13)) if len(s) else None

    files["residual_vs_speed"] = _components_figure(
        fits, labels, by_speed, ("along the motion", "across"), "image speed of the feature [px/s]",
        "time offset: along-motion residual grows with the speed", out_dir / f"{prefix}residual_vs_speed.png")

    # 5. IMU residuals vs angular rate and specific force, per axis
    fig, axes = plt.subplots(2, 3, figsize=(11, 5.6), sharey="row")
    for lab in labels:
        imu = fits[lab].imu
        if len(imu.step) < 10:
            continue
        for i in range(3):
            x = imu.gyro[:, i]
            edges = np.quantile(x, np.linspace(0, 1, 11))
            c, m, _ = _binned(x, imu.residual[:, i], edges, np.mean, min_count=5)
            axes[0, i].plot(c, m, "o-", label=lab)
            x = imu.accel[:, i]
            edges = np.quantile(x, np.linspace(0, 1, 11))
            c, m, _ = _binned(x, imu.residual[:, 6 + i], edges, np.mean, min_count=5)
            axes[1, i].plot(c, m, "o-", label=lab)
    for i, a in enumerate("xyz"):
        axes[0, i].set_xlabel(f"angular rate ω_{a} [rad/s]")
        axes[1, i].set_xlabel(f"specific force a_{a} [m/s²]")
        for row in range(2):
            axes[row, i].axhline(0, color="k", lw=0.5)
            axes[row, i].legend(fontsize=7)
    axes[0, 0].set_ylabel("whitened IMU rotation residual")
    axes[1, 0].set_ylabel("whitened IMU velocity residual")
    fig.suptitle("IMU residuals per axis (gyro intrinsics / g-sensitivity / accel intrinsics grow with these)",
                 fontsize=9)
    files["imu_residuals"] = save_figure(fig, out_dir / f"{prefix}imu_residuals.png")

    # 6. innovations over time: χ²/dof of the landmarks processed per step, and the gated fraction
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    for lab in labels:
        L = fits[lab].landmarks
        res = fits[lab].result
        if len(L.step) == 0:
            continue
        steps = np.unique(L.step)
        t_img = res.t_ns
        t0 = t_img[0]
        ratio, gated, ts = [], [], []
        for k in steps:
            sel = L.step == k
            ratio.append(L.d2[sel].sum() / max(L.dof[sel].sum(), 1))
            gated.append(np.mean(~L.accepted[sel]))
            ts.append(k)
        ts = np.array(ts, dtype=float)
        ts = (ts - ts[0]) / max(1.0, (len(t_img) - 1) / max((t_img[-1] - t0) * 1e-9, 1e-9))
        ax[0].semilogy(ts, ratio, ".", ms=3, label=lab)
        ax[1].plot(ts, np.convolve(gated, np.ones(10) / 10, mode="same"), label=lab)
    ax[0].axhline(1.0, color="k", lw=0.6)
    ax[0].set_xlabel("time [s]")
    ax[0].set_ylabel("χ²/dof of the step's landmarks (ungated)")
    ax[1].set_xlabel("time [s]")
    ax[1].set_ylabel("fraction rejected by the 95% gate (10-step mean)")
    ax[1].axhline(0.05, color="k", lw=0.6, ls="--")
    for a in ax:
        a.legend(fontsize=7)
    files["innovations"] = save_figure(fig, out_dir / f"{prefix}innovations.png")

    # 7. whitened χ² per term over time against its two-sided 95% bounds (camera per second, IMU per step)
    files["chi2_per_term"] = _chi2_over_time(fits, labels, out_dir / f"{prefix}chi2_per_term.png")
    return files


def _chi2_over_time(fits, labels, path) -> str:
    """Camera: Σd²/Σdof of the landmarks of each second (ungated) with the χ² bounds of that dof;
    IMU: the whitened 15-dof residual of each step (at the updated state: an upper bound is not a
    test, the band shows the noise model's scale)."""
    from scipy.stats import chi2

    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    for lab in labels:
        rec = fits[lab]
        L, t_img = rec.landmarks, rec.result.t_ns
        if len(L.step):
            k0 = int(np.min(L.step))
            sec = np.floor((L.step - k0) / max(1.0, (len(t_img) - 1) / max((t_img[-1] - t_img[0]) * 1e-9, 1e-9)))
            ts, ratio, lo, hi = [], [], [], []
            for b in np.unique(sec):
                sel = sec == b
                d = int(L.dof[sel].sum())
                if d == 0:
                    continue
                ts.append(b + 0.5)
                ratio.append(L.d2[sel].sum() / d)
                lo.append(chi2.ppf(0.025, d) / d)
                hi.append(chi2.ppf(0.975, d) / d)
            line, = ax[0].plot(ts, ratio, "o-", ms=3, label=lab)
            ax[0].fill_between(ts, lo, hi, color=line.get_color(), alpha=0.15)
        imu = rec.imu
        if len(imu.step):
            ax[1].semilogy(np.arange(len(imu.step)), np.maximum(np.sum(imu.residual**2, axis=1), 1e-6), ".", ms=2,
                           label=lab)
    ax[0].axhline(1.0, color="k", lw=0.5)
    ax[0].set_xlabel("time [s]")
    ax[0].set_ylabel("camera χ²/dof per second (ungated)")
    ax[0].set_title("shaded: two-sided 95% bounds for that second's dof", fontsize=8)
    ax[1].axhline(chi2.ppf(0.975, 15), color="k", lw=0.6, ls="--")
    ax[1].set_xlabel("step")
    ax[1].set_ylabel("IMU whitened χ² (15 dof) at the update")
    ax[1].set_title("dashed: 97.5% quantile of χ²(15). ≈ 0 in a filter (the new state absorbs the IMU term);\n"
                    "the smoother's IMU χ² is in summary.json chi2_by_term (floor 1e-6)", fontsize=7)
    for a in ax:
        a.legend(fontsize=7)
    save_figure(fig, path)
    return Path(path).name


def smoother_chi2_figure(terms: dict, path, bin_s: float = 1.0) -> str:
    """The oracle's residual analysis: each term's whitened χ²/dim per ``bin_s`` seconds (every
    factor scored at the last estimate in which all its variables were still in the window,
    smoother/oracle.py), with the two-sided 95% bounds of the bin's dimension. ``terms``: the
    smoother result's ``extra["chi2_terms"]`` (t_s, term, chi2, dim per factor)."""
    from scipy.stats import chi2

    plt = pyplot()
    t, kind, c, d = (np.asarray(terms[k]) for k in ("t_s", "term", "chi2", "dim"))
    names = [n for n in ("camera", "imu", "composition", "position", "prior") if np.any(kind == n)]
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
        ax.set_xlabel("time [s]")
    axes[0, 0].set_ylabel(f"whitened χ²/dim per {bin_s:g} s\n(shaded: two-sided 95% bounds)")
    fig.suptitle("per term, dim = its rows; the variables that absorb part of a term's residual are "
                 "subtracted only for the whole graph (summary.json dof): an IMU factor meets as many new "
                 "variables as it has rows, so its χ²/dim sits far below 1", fontsize=7)
    save_figure(fig, path, rect=(0, 0, 1, 0.9))
    return Path(path).name
