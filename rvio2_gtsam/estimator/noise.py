"""Noise levels measured from the data instead of assumed (docs/real_data.md).

**Pixel noise** (``--pixel-noise auto``): the square-root filter triangulates every landmark it
tests at the predicted window and keeps its pixel residuals ``ẑ − z`` (2M per landmark of M
observations, of which 3 dof went into λ: each coordinate is scaled by ``√(2M/(2M − 3))``). Their
robust scale ``σ = 1.4826 · MAD`` is the inlier pixel noise: the MAD ignores the heavy tails (tracks
that slide, pose prediction error), which a fraction of outliers below one half does not move much.
The measuring fit runs once, at σ = max(declared, ``PROBE_PIXEL_NOISE``): its χ² gate is loose, so
the MAD is taken over nearly every landmark. Refitting at the measured σ and measuring again is a
self-reinforcing selection (a tighter gate keeps only the tighter landmarks): on V1_01 it went
0.31 → 0.21 px and the ATE rose from 3.4 to 4.2 cm. What was tried first and rejected: the MAD of the
*whitened projected innovations* ``S^{-1/2} r₂`` (``S = J P Jᵀ + I``), iterated: on V1_01 it fell round
after round (1 → 0.33 → 0.18 px: the core of those innovations is narrower than N(0, 1) while 10 %
lie beyond 3σ), the gate then refused the informative landmarks and the filter diverged (ATE 8 m).
Reported with σ: the outlier fraction (pixel
coordinates beyond 3σ) and the tail weight of the landmark innovations (whitened innovations beyond
3), both 0.27 % for a Gaussian: "heavy tails" when far above. The measuring fit uses at most
``PIXEL_SPAN_S`` of data.

**IMU noise at rest** (``--imu-noise auto``): the IMU terms integrate the samples over an image
interval τ, so what matters of the noise is the scatter of τ-averages, not of single samples (rotor
vibration at > 10 Hz has a large sample std and averages out over τ). Over the rest the
initialization found, the per-axis std of the τ-means times √τ is a white-noise density; a χ² test
of the variance (``IMU_TEST_P``) says whether the declared density (imu0/sensor.yaml) explains it.
EuRoC V1_01 at rest, rotors on: gyro 1.3e-3 rad/s/√Hz (7.7× the ADIS16448's 1.7e-4), accel
0.016 m/s²/√Hz (8× its 2e-3), both rejected at p ≪ 1e-3. The rest scatter is the sensor's noise *plus*
the real vibration of the airframe, which the IMU measures correctly and which is then not an
error of the IMU term. What decides which part the IMU term must carry is the fit: on V1_01 (filter,
σ_px measured) the ATE was 3.4 cm with the datasheet densities, 2.6 cm with the gyro's measured
scale, 5.1 cm with both, 4.8 cm with the accel's only. The gyroscope's scale is applied
(``GYRO_SCALE_APPLIED``): its rest scatter is vibration-rectified error (MEMS gyros' vibration and
g-sensitivity), the accelerometer's is reported and not applied. Never scaled down (a datasheet
density is the sensor's floor); without a rest window nothing is measured. ``--imu-noise-scale``
overrides.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2

PROBE_PIXEL_NOISE = 1.0  # px: the σ of the measuring fit (at least the declared one): a loose gate
PIXEL_SPAN_S = 40.0  # data used to measure the pixel noise [s after the first image]
MAD_TO_SIGMA = 1.4826  # σ = 1.4826 · MAD for a Gaussian
MIN_PIXEL_NOISE = 0.05  # px: below a twentieth of a pixel a measured σ is a tracker artefact
GYRO_SCALE_APPLIED, ACCEL_SCALE_APPLIED = True, False  # module docstring: what the V1_01 fits showed
IMU_TEST_P = 1e-3  # the declared density is kept unless a χ² test of the rest variance rejects it at this level
TAIL_SIGMAS = 3.0


@dataclass
class PixelNoise:
    """The measured inlier pixel noise and what the innovations say about outliers."""

    sigma_px: float
    source: str  # "measured", "declared" (cam0/sensor.yaml pixel_noise) or "given" (--pixel-noise PX)
    rounds: list = field(default_factory=list)  # [(σ fitted with [px], measured σ / that σ)] per round
    outlier_fraction: float = float("nan")  # pixel coordinates beyond TAIL_SIGMAS · sigma_px (Gaussian: 0.27 %)
    tail_fraction: float = float("nan")  # whitened landmark innovations beyond TAIL_SIGMAS at the probe σ
    n_innovations: int = 0

    def as_json(self) -> dict:
        g = lambda x: None if x is None or not np.isfinite(x) else float(f"{x:.4g}")  # noqa: E731
        return {"sigma_px": g(self.sigma_px), "source": self.source, "outlier_fraction": g(self.outlier_fraction),
                "tail_fraction": g(self.tail_fraction), "gaussian_fraction": g(chi2.sf(TAIL_SIGMAS**2, 1)),
                "n_innovations": self.n_innovations,
                "rounds": [{"fitted_with_px": g(a), "measured_over_fitted": g(b)} for a, b in self.rounds]}


def innovation_statistics(result) -> tuple[float, float, float, int]:
    """``(robust pixel σ [px], outlier fraction, tail fraction, n)`` of a filter result's tested landmarks."""
    inn = result.extra.get("camera_innovations")
    if inn is None or len(inn["whitened"]) == 0:
        return float("nan"), float("nan"), float("nan"), 0
    r = np.asarray(inn["pixel_residual_px"], dtype=float)
    w = np.asarray(inn["whitened"], dtype=float)
    sigma = MAD_TO_SIGMA * float(np.median(np.abs(r - np.median(r))))
    return sigma, float(np.mean(~inn["accepted"])), float(np.mean(np.abs(w) > TAIL_SIGMAS)), int(r.size)


def measure_pixel_noise(dataset, model, window: int = 15, init: str = "auto", span_s: float | None = None,
                        progress: bool = False) -> PixelNoise:
    """σ [px] from the pixel residuals of one filter fit at the probe σ (module docstring)."""
    span_s = PIXEL_SPAN_S if span_s is None else span_s  # at call time: rvio2_gtsam/options.py may rebind it
    from .run import run_estimator
    from .steps import slice_dataset

    part = dataset
    if dataset.images is not None and len(dataset.images):
        t_first = (int(dataset.images.t_ns[0]) - int(dataset.imu.t_ns[0])) * 1e-9
        part = slice_dataset(dataset, None, max(t_first, 0.0) + span_s)
    probe = max(float(model.pixel_noise), PROBE_PIXEL_NOISE)
    res = run_estimator("filter", part, replace(model, pixel_noise=probe), window=window, init=init, progress=progress)
    sigma, outliers, tails, n = innovation_statistics(res)
    if not np.isfinite(sigma):
        return PixelNoise(float(model.pixel_noise), "not measured: no landmark to measure it on", [(probe, float("nan"))])
    sigma = max(sigma, MIN_PIXEL_NOISE)
    # outliers at σ: observations (pixel coordinates) beyond TAIL_SIGMAS · σ; 0.27 % for a Gaussian
    r = np.asarray(res.extra["camera_innovations"]["pixel_residual_px"], dtype=float)
    outliers = float(np.mean(np.abs(r - np.median(r)) > TAIL_SIGMAS * sigma))
    return PixelNoise(sigma, "measured", [(probe, sigma / probe)], outliers, tails, n)


@dataclass
class ImuNoiseAtRest:
    """White-noise densities measured at rest at the image interval's scale, and the scale applied."""

    gyro_density: float  # rad/s/√Hz (RMS over the axes)
    accel_density: float  # m/s²/√Hz
    declared: tuple  # (gyro, accel) of imu0/sensor.yaml
    scale: tuple  # (k_g, k_a) the measured densities ask for (1 where the declared one passed the test)
    applied: tuple  # (k_g, k_a) applied to the model (GYRO_SCALE_APPLIED, ACCEL_SCALE_APPLIED)
    rest_s: float
    interval_s: float
    p_values: tuple  # of the χ² test of each declared density

    def as_json(self) -> dict:
        g = lambda x: float(f"{x:.4g}")  # noqa: E731
        return {"gyro_density": g(self.gyro_density), "accel_density": g(self.accel_density),
                "declared": [g(x) for x in self.declared], "scale_measured": [g(x) for x in self.scale],
                "scale_applied": [g(x) for x in self.applied],
                "rest_s": g(self.rest_s), "interval_s": g(self.interval_s), "p_values": [float(p) for p in self.p_values]}


def imu_noise_at_rest(imu, t0_ns: int, t1_ns: int, interval_s: float, declared: tuple[float, float]) -> ImuNoiseAtRest | None:
    """Densities from the τ-means of the samples in ``[t0_ns, t1_ns]`` (module docstring); None if the
    rest holds fewer than 8 intervals."""
    sel = (imu.t_ns >= t0_ns) & (imu.t_ns <= t1_ns)
    t = (imu.t_ns[sel] - t0_ns) * 1e-9
    if len(t) < 2:
        return None
    dt = float(np.median(np.diff(t)))
    n = max(int(round(interval_s / dt)), 1)
    m = len(t) // n
    if m < 8:
        return None
    tau = n * dt
    out, scale, p = [], [], []
    for x, sigma_declared in zip((imu.gyro[sel], imu.accel[sel]), declared):
        means = x[: m * n].reshape(m, n, 3).mean(axis=1)
        var = means.var(axis=0, ddof=1) * tau  # density² per axis
        density = float(np.sqrt(var.mean()))
        dof = 3 * (m - 1)
        stat = dof * var.mean() / sigma_declared**2  # χ²(dof) if the declared density is right
        p_val = float(chi2.sf(stat, dof))
        out.append(density)
        p.append(p_val)
        scale.append(max(1.0, density / sigma_declared) if p_val < IMU_TEST_P else 1.0)
    applied = (scale[0] if GYRO_SCALE_APPLIED else 1.0, scale[1] if ACCEL_SCALE_APPLIED else 1.0)
    return ImuNoiseAtRest(out[0], out[1], tuple(declared), tuple(scale), applied, (t1_ns - t0_ns) * 1e-9, tau,
                          tuple(p))


def noise_model(dataset, model, pixel_noise="auto", imu_noise="auto", window: int = 15, init: str = "auto",
                progress: bool = False, recording=None):
    """``(model, report)``: ``model`` with the pixel and IMU noise the data call for, ``report`` (for
    summary.json ``noise``) saying what was measured and used. ``pixel_noise``: ``"auto"`` (measured unless
    cam0/sensor.yaml declares ``pixel_noise``), ``"measure"`` (always) or a number [px]. ``imu_noise``:
    ``"auto"`` (measured at the rest, module docstring) or ``"declared"``. ``recording``: the whole recording
    ``dataset`` was cut from (``--start``/``--end``); when the span has no rest, the IMU noise is measured at the
    recording's (the same sensor, the report says where)."""
    from .initialization import find_rest

    report = {}
    if imu_noise == "auto" and model.imu_noise_scale == (1.0, 1.0) and init in ("auto", "rest"):
        source, imu_data = "measured at rest", dataset
        try:
            rest = find_rest(dataset, model.nominal)
        except Exception:  # noqa: BLE001  (no rest: the initialization itself will say so)
            rest = None
        if rest is None and recording is not None and recording is not dataset:
            try:
                rest = find_rest(recording, model.nominal)
                t0 = int(recording.imu.t_ns[0])
                source, imu_data = (f"measured at rest {(rest.t0_ns - t0) * 1e-9:.1f}–{(rest.t1_ns - t0) * 1e-9:.1f} s of "
                                    "the recording, outside the span fitted"), recording
            except Exception:  # noqa: BLE001
                rest = None
        dt_img = (float(np.median(np.diff(dataset.images.t_ns))) * 1e-9
                  if dataset.images is not None and len(dataset.images) > 1 else 0.05)
        n0 = model.imu_noise
        at_rest = None if rest is None else imu_noise_at_rest(
            imu_data.imu, rest.t0_ns, rest.t1_ns, dt_img,
            (n0.gyro_noise_density / model.imu_noise_scale[0], n0.accel_noise_density / model.imu_noise_scale[1]))
        if at_rest is not None:
            k_g, k_a = at_rest.applied
            model = replace(model, imu_noise=replace(n0, gyro_noise_density=n0.gyro_noise_density * k_g,
                                                     accel_noise_density=n0.accel_noise_density * k_a), imu_noise_scale=(k_g, k_a))
            report["imu"] = {"source": source, **at_rest.as_json()}
        else:
            report["imu"] = {"source": "declared (no rest to measure it on)"}
    else:
        report["imu"] = {"source": "declared" if model.imu_noise_scale == (1.0, 1.0) else "given",
                         "scale_applied": list(model.imu_noise_scale)}
    if "camera" in model.sensors and dataset.tracks is not None and len(dataset.tracks):
        declared = dataset.camera_sensor is not None and getattr(dataset.camera_sensor, "pixel_noise_declared", False)
        if pixel_noise == "measure" or (pixel_noise == "auto" and not declared):
            pn = measure_pixel_noise(dataset, model, window=window, init=init, progress=progress)
            model = replace(model, pixel_noise=pn.sigma_px)
            report["pixel"] = pn.as_json()
        elif pixel_noise == "auto":
            report["pixel"] = {"sigma_px": model.pixel_noise, "source": "declared (cam0/sensor.yaml pixel_noise)"}
        else:
            model = replace(model, pixel_noise=float(pixel_noise))
            report["pixel"] = {"sigma_px": float(pixel_noise), "source": "given (--pixel-noise)"}
    return model, report
