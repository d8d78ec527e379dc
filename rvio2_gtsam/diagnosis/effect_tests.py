"""Effect tests: for every effect of CONVENTIONS §5 that the model does not hold, refit with it
added (``Model.with_effect``) using the square-root filter, and test its estimate.

Statistic (per candidate effect ``e`` of dimension ``m``): the **Wald test** of the refit's final
estimate ``θ̂`` against the nominal value ``θ₀`` with the refit's posterior covariance ``P``
(the marginal of the effect block of the filter's final information, i.e. with every other
estimated variable accounted for, not held fixed)::

    W = (θ̂ − θ₀)ᵀ P⁻¹ (θ̂ − θ₀)  ~  χ²(m)  if the effect is absent,   p = chi2.sf(W, m)

(``log10_p`` is evaluated in log space, so that p-values below 1e-308 still rank). Supporting
evidence: χ²/dof of the camera innovations before and after adding the effect (gated, as the
filter reports it, and ungated: every landmark that triangulated; see recording.py), the fraction
of landmarks the χ² gate rejects, and the ATE where there is ground truth.

Observability. A parameter is *informed by the data* when the refit's posterior σ of every
component is well below its prior σ (``factors.effects.Effect.prior_sigma``):
``σ_post/σ_prior < OBSERVABLE_RATIO = 0.5`` (at least a 4× gain in information on every
component). Along an unobservable direction the filter only has its prior, so the ratio stays
near 1 (up to linearization errors); the self-calibration paper (Yang et al., §7, Tables 2–3,
../shared/papers/003_…) lists the motions that make parameters unobservable: constant angular
rate about a gyro axis (``D_w``: ω₁ → d_w1; ω₂ → d_w2, d_w3; ω₃ → d_w4..6), constant specific force
along an accelerometer axis (``D_a``: a₁ → d_a1; a₂ → d_a2, d_a3; a₃ → d_a4..6; ``T_g``: a₁ → t1..t3,
a₂ → t4..t6, a₃ → t7..t9), pure translation (``p_I_C``), one-axis rotation (``p_I_C`` along the
axis), constant angular and linear velocity or constant angular velocity and global acceleration
(``t_d``). So on ``planar`` motion (yaw only, constant height) ``gyro_intrinsics``,
``gyro_g_sensitivity``, ``accel_intrinsics`` (a₃ = g) and ``extrinsic_translation`` (its z) are
partly unobservable. An effect is ``observable`` only if *every* component is informed; an
unobservable effect is never a finding: its p-value is reported with ``"observable": false``.

Decision ("consistent"). Family-wise error α = ``ALPHA = 1e-3`` over the candidates, Bonferroni
corrected: an observable effect is a finding when ``p < α / n_candidates`` (≈ 9e-5 for 11
candidates). The data are consistent with the model when no finding is *recommended* (see
Recommendation below: a significant effect whose refit predicts worse is not evidence) **and** the
base fit's ungated χ²/dof is inside ``CHI2_BAND`` (see ``consistency_band``).

A refit that fits the data worse than the base fit has diverged (``diverged``: the models are
nested, so this is a failure of the filter's linearization, not evidence); it is never a finding.

A second test of the same refit, reported next to it: the **likelihood-ratio test**
(``likelihood_ratio``), from the filter's prediction-error log-likelihood of the two fits on the
measurements both used. Wald and LR are asymptotically equivalent under the null; the Wald test
decides (it needs only the refit's marginal; the LR sum depends on which landmarks both fits
triangulated), and a large gap between the two flags a refit whose linearization is doubtful.

Plausibility. The prior σ of each effect (``Effect.prior_sigma``) is the size of a realistic
error of that calibration parameter; the hidden magnitudes of the studies are ≤ 1 prior σ. A refit
whose estimate lies more than ``PLAUSIBLE_PRIOR_SIGMAS = 4`` prior σ from nominal on some component
(a gyro misalignment of 0.24 rad, a 13 % accelerometer scale) is ``"plausible": false``: the data
want the parameter, but at a value no sensor of this kind has, so the effect is absorbing a misfit
of another kind (on EuRoC MH_01 the IMU intrinsics absorb the Leica's 137 ms time offset). It
stays a finding (the model is inconsistent either way) and is ranked after the plausible ones.

Recommendation. A finding says the data want the parameter; it is *recommended* (the verdict "add
X") only when its refit also predicts the data better: the filter's innovations are one-step-ahead
predictions, each measurement scored before it is used (the prequential / prediction-error
likelihood, Dawid 1984), so the summed ``νᵀS⁻¹ν + log det S`` on the measurements both fits used is
an out-of-sample score. ``predictive_gain`` = base minus refit (> 0: the refit predicts better), over
all of them (each d² capped at its χ²(dof) ``GAIN_CAP_QUANTILE``: heavy tails must not decide a comparison)
and over the second half of the data alone (``predictive_gain_late``: the effect
estimated on the first half, scored on the second: a split-half check), both must be positive; and
where there is ground truth the refit's ATE must not exceed the base's by more than
``ATE_TOLERANCE`` *and* by more than chance (``ate_worse``: a paired batch-means test of the two
fits' per-pose errors, one-sided p < ``ATE_ALPHA``): the ground truth vetoes what the measurements
support only when it is sure. A significant effect whose refit predicts worse is absorbing a misfit
it does not explain. When no finding is recommended the verdict is "no candidate explains the
misfit". Why these rules, measured: docs/diagnosis.md "Design notes".

Significant, not needed (``demote_not_needed``). When the base fit has nothing to explain — its ungated
χ²/dof inside the band and no location of the misfit — a recommendation must still remove a real part of
what little misfit there is: at least ``NEEDED_SHARE`` of the base's excess χ²/dof (``c₀ − 1``), else it
is "significant, not needed" (``not_needed``) and the data are consistent. A significant Wald test on
56 000 observations can be a parameter absorbing a sliver of an unmodelled effect (a lens beyond
radial_distortion: focal_length at 1.007 → 1.007); a hidden accelerometer scale error leaves no location
either but takes 91 % of the excess (1.011 → 1.001) and stays recommended.

Grouping (``group_findings``). When a model misses one effect, most candidates are findings: each
absorbs part of the same misfit (with a hidden 10 ms time offset on 30 s of handheld data, a rolling
shutter, the extrinsic translation, the principal point and both distortions are significant too).
Their refits remove the *same part of the model's residual*. Per camera observation ``o`` (matched
by feature id and image; residuals beyond residuals.OUTLIER_PX left out) with ``r(o)`` the model's
pixel residual ẑ − z (recording.py), a refit's correction is ``Δ_X(o) = r(o) − r_X(o)``;
``Σ Δ_Y·r`` is the part of the residual ``Y``'s refit explains (to first order half its χ² drop),
and the share of it that ``X``'s refit removes as well is
``share(Y|X) = Σ_o Δ_Y·Δ_X / Σ_o Δ_Y·r`` (``absorbed_share``): ≈ 1 when whatever ``Y`` explains
``X`` explains too, ≈ 0 when ``X`` leaves it (a distinct misfit). The noise in a refit's correction
(landmarks re-triangulated at other poses) is uncorrelated with ``r`` and ``Δ_X`` and cancels from
both sums. The findings are taken in the order of the evidence that their refit explains the data
(recommended first, by ``evidence_order``: inside the band first, then the larger predictive gain where
two refits' gains compare, else the stronger Wald test); a finding
``Y`` whose share under an earlier head ``X`` is at least ``ABSORB_SHARE`` *absorbs the same misfit
as X*: ``absorbed_by = X``, ranked under ``X``, never the verdict (its own ``recommended`` is kept:
it passes the test, but what it explains ``X`` explains better). Only recommended findings head a
group. A recommended finding that no head covers is a head of its own: a second, distinct misfit
(the next loop names it); a finding that is not recommended and that no head covers stays on its
own: it absorbs a misfit it does not explain. Shares are per observation, not per innovation (a
refit can schedule other landmarks), and not the regression ``Σ Δ_X·Δ_Y / Σ |Δ_Y|²`` (the noise of
``Δ_Y`` inflates its denominator); the shares measured: docs/diagnosis.md "Design notes".

Noise model (``noise_tests``, from the base fit's landmark innovations ``d²`` with their dof): the
**level** (``pixel_noise``): a sign test of ``d² > median χ²(dof)`` (half the landmarks under a right
σ; binomial, two-sided), estimate ``σ · √(median(d²/dof) / median(χ²(dof)/dof))``; the **tails**
(``heavy_tails``): the fraction of landmarks beyond the χ²(dof) ``TAIL_QUANTILE`` against its
expected ``1 − TAIL_QUANTILE`` (binomial, one-sided). They are not §5 effects (nothing to add): they
say whether the misfit lives in the noise model.

Ranking (most evident first): groups (a head, then the findings it absorbs); recommended heads first
(``evidence_order``), then
observable effects before unobservable ones, healthy refits before diverged ones, plausible
estimates before implausible ones, then by p-value
(``log10_p``), ties (p-values equal in floating point, both far below any threshold) broken by the
refit's ungated χ²/dof (the effect that explains the data better first).
"""
from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaln

from factors.calibration import RADTAN
from factors.effects import EFFECT_NAMES, effects_where, get_effect

from ..estimator.model import Model
from . import pool as fit_pool
from .recording import SAMPLING_SIGMAS, FitRecord, RefitDiverged, common_innovations
from .worker import _job

ALPHA = 1e-3  # family-wise false-alarm probability of the diagnosis
OBSERVABLE_RATIO = 0.5  # σ_post / σ_prior below this on every component = informed by the data
PLAUSIBLE_PRIOR_SIGMAS = 4.0  # an estimate farther than this many prior σ from nominal is implausible
RADTAN_ONLY = effects_where(lens_model=RADTAN)  # the registry's (factors/effects.py)
ATE_TOLERANCE = 1.05  # a recommended refit's ATE is not 5 % above the base fit's ...
ATE_ALPHA = 0.01  # ... by more than chance: one-sided p of the paired ATE comparison (ate_worse)
ATE_BLOCKS = 10  # the comparison's blocks of time (evaluation.metrics.ate_comparison)
TAIL_QUANTILE = 0.999  # heavy_tails: landmarks beyond this χ²(dof) quantile
CHI2_BAND = (0.85, 1.15)  # the consistency band of the ungated χ²/dof before its sampling σ (consistency_band)
DIVERGED_RATIO = 1.02  # a refit whose ungated χ²/dof exceeds the base's by this factor (plus sampling σ) diverged
GAIN_CAP_QUANTILE = 0.999  # the predictive gain's robust cap of each innovation's d²
ABSORB_SHARE = 0.5  # a finding whose explained residual an earlier head removes to this share is absorbed
COMPARABLE_FRACTION = 0.5  # two refits' predictive gains are compared when both share this much of the model's innovations
NEEDED_SHARE = 0.5  # nothing localized and χ²/dof in the band: a recommended refit removes this share of the excess


def decision_threshold(alpha: float, n_candidates: int) -> float:
    """Per-test p threshold: the family-wise error ``alpha`` over the candidates (Bonferroni)."""
    return alpha / max(n_candidates, 1)


def consistency_band(dof: int) -> tuple[float, float]:
    """Accepted range of the base fit's ungated χ²/dof.

    Under a correct model the ungated innovations are χ²(dof) up to the filter's linearization;
    the sampling spread of χ²/dof (√(2/dof) ≈ 0.008 at 30 000 dof) is below the spread from the
    filter's linearization, which grows with the motion and the data length. Measured on clean
    simulated handheld data: 0.985–1.019 (20 seeds of 6 s, docs/results/diagnosis_clean.md), 0.996
    (10 s). The band is ``CHI2_BAND`` widened by ``SAMPLING_SIGMAS`` sampling σ: loose on purpose, because the effect
    tests are the sharper detector (hidden effects at the magnitudes of docs/simulator.md give
    1.01–6.3 here, several inside the band, all found by their test); the band catches a misfit
    no §5 effect explains (wrong noise densities, outliers)."""
    s = SAMPLING_SIGMAS * math.sqrt(2.0 / max(dof, 1))
    return CHI2_BAND[0] - s, CHI2_BAND[1] + s


def log10_chi2_sf(x: float, k: int) -> float:
    """log10 of the χ²(k) upper tail, accurate where ``chi2.sf`` underflows (asymptotic
    ``Γ(s, y) ≈ y^(s−1) e^(−y) (1 + (s−1)/y)``, s = k/2, y = x/2)."""
    from scipy.stats import chi2  # here: the report's figures unpickle this module's types on the workers

    if not np.isfinite(x):
        return -math.inf
    p = chi2.sf(x, k)
    if p > 1e-300:
        return math.log10(p)
    s, y = 0.5 * k, 0.5 * x
    ln = (s - 1) * math.log(y) - y - gammaln(s) + math.log1p((s - 1) / y)
    return ln / math.log(10)


@dataclass
class EffectTest:
    """The test of one candidate effect."""

    name: str
    dof: int
    statistic: float = float("nan")
    p_value: float = float("nan")
    log10_p: float = float("nan")
    observable: bool = False
    estimate: list = field(default_factory=list)
    sigma: list = field(default_factory=list)
    nominal: list = field(default_factory=list)
    sigma_ratio: list = field(default_factory=list)  # σ_post / σ_prior per component
    chi2_per_dof: float = float("nan")  # refit, gated (the filter's)
    chi2_per_dof_ungated: float = float("nan")
    gated_fraction: float = float("nan")
    ate_m: float | None = None
    finding: bool = False
    explains_data: bool = False  # the refit's ungated χ²/dof is inside the consistency band, or below it
    diverged: bool = False  # the refit fits worse than the base: its linearization failed (nested models)
    plausible: bool = True  # every component within PLAUSIBLE_PRIOR_SIGMAS prior σ of the nominal value
    prior_sigmas_from_nominal: float = float("nan")  # max_i |θ̂_i − θ₀_i| / σ_prior
    error: str | None = None  # the refit failed, or was stopped early (then ``diverged`` and ``stopped_at``)
    stopped_at: float | None = None  # share of the data at which a diverging refit was stopped
    seconds: float = float("nan")
    # likelihood-ratio test by refitting (the same refit): see likelihood_ratio()
    lr_statistic: float = float("nan")
    lr_log10_p: float = float("nan")
    lr_common_fraction: float = float("nan")  # share of the base fit's innovations both fits used
    predictive_gain: float = float("nan")  # Σ(ν'S⁻¹ν + log det S) base − refit on common innovations (> 0: refit better)
    predictive_gain_late: float = float("nan")  # the same on the second half of the data
    ate_ratio: float = float("nan")  # refit ATE / base ATE (ground truth only)
    ate_p: float = float("nan")  # one-sided p of "the refit's ATE is not larger" (ate_worse)
    recommended: bool = False  # finding, plausible, predicts better (both halves), ATE not significantly worse
    absorbed_by: str | None = None  # the head finding whose refit explains the same misfit better (group_findings)
    absorbed_share: float = float("nan")  # share(self | absorbed_by), else the largest under any head
    misfit_location: object = None  # the refit's misfit_location.MisfitLocation (what structure it leaves)
    removes: list = field(default_factory=list)  # per base location: (no longer significant, share removed)
    leaves_misfit: bool = False  # passed every test of a recommendation, but its refit leaves the localized misfit
    excess_removed: float = float("nan")  # share of the base fit's excess χ²/dof (c₀ − 1) the refit removes
    not_needed: bool = False  # passed every test of a recommendation, but the base had nothing for it to explain


@dataclass
class NoiseTest:
    """A test of the noise model on the base fit's landmark innovations (module docstring)."""

    name: str  # "pixel_noise" | "heavy_tails"
    statistic: float
    p_value: float
    log10_p: float
    estimate: float  # pixel_noise: the σ [px] the innovations want; heavy_tails: the fraction beyond the quantile
    expected: float  # pixel_noise: the model's σ [px]; heavy_tails: 1 − TAIL_QUANTILE
    significant: bool
    explanation: str


@dataclass
class Candidates:
    """The base fit, every refit and the tests, ranked."""

    model: Model
    base: FitRecord
    refits: dict  # name -> FitRecord (absent when the refit failed)
    tests: list  # [EffectTest], ranked
    alpha: float
    threshold: float  # per-test p threshold (Bonferroni)
    band: tuple
    consistent: bool
    skipped: dict  # name -> reason (not applicable to this data set)
    seconds: float
    noise_tests: list = field(default_factory=list)  # [NoiseTest]
    verdict: str = ""  # "consistent" | "add NAME" | "no candidate explains the misfit"
    location: object = None  # the base fit's misfit_location.MisfitLocation
    unexplained: list = field(default_factory=list)  # [(base Location, nearest refit's name or None, its share removed)]


def candidate_effects(model: Model) -> tuple[list[str], dict[str, str]]:
    """The effects of §5 not in the model that apply to its camera, and the ones skipped (why)."""
    out, skipped = [], {}
    for name in EFFECT_NAMES:
        if name in model.effects:
            continue
        sensor = get_effect(name).sensor
        if sensor not in getattr(model, "sensors", ("imu", "camera")):  # a sensor the data set does not hold
            skipped[name] = f"no {sensor} sensor in the data set"
            continue
        if name in RADTAN_ONLY and model.nominal.camera.distortion_model != RADTAN:
            skipped[name] = f"defined for the radial-tangential model only (camera: {model.nominal.camera.distortion_model})"
            continue
        out.append(name)
    return out, skipped


@dataclass
class Speculation:
    """Fits the caller will probably want once ``run_fits`` is done (the diagnosis: the drift test's
    random-walk refits of the verdict's effect), started early so that they fill the cores the
    last refits leave idle. ``propose(results)`` is called whenever a fit ends, with every result
    so far (``None`` where not done yet), and returns ``{key: Model}``; a key is fitted once, with the
    plain ``options`` (no early-stop reference), ahead of the queued fits, and lands in ``results``.
    Speculation changes when a fit runs, never what it gives."""

    propose: Callable[[list], dict]
    results: dict = field(default_factory=dict)  # key -> the fit (FitRecord, or what _job returned)


def run_fits(dataset, models: list[Model], window: int = 15, init: str = "auto", workers: int | None = None,
             options: dict | None = None, progress: bool = False, base_first: bool = False, say=None,
             speculation: Speculation | None = None) -> list:
    """Fit every model (recording filter), on ``workers`` local processes (default: every core).

    ``base_first``: ``models[0]`` is the base fit. It starts first, the other workers start refits
    beside it; once it is done, ``say`` (a callable taking a line) is told how long the rest will
    take, and every refit started after it runs with the base's running χ² as its early-stop
    reference (recording.RefitDiverged, returned in its place). ``speculation``: see
    :class:`Speculation` (used with more than one worker; alone, nothing is gained by it)."""
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, wait

    from tqdm import tqdm

    opts = dict(options or {})
    workers = max(1, min(workers or os.cpu_count() or 1, len(models)))
    bar = tqdm(total=len(models), desc="diagnose", unit="fit", disable=None if progress else True)
    results: list = [None] * len(models)

    def after_base(base, started: int) -> dict:
        """The options of the refits started from now on (the early-stop reference); says the time left."""
        if isinstance(base, str):
            return opts
        left = len(models) - 1 - started
        if say is not None and len(models) > 1:
            rounds = -(-left // workers) + (1 if started else 0)
            say(f"diagnose: the base fit took {base.seconds:.0f} s; {len(models) - 1} refits on {workers} "
                f"worker{'s' if workers > 1 else ''}: about {rounds * base.seconds:.0f} s more for them (a refit that "
                "diverges is stopped early), then the drift test and the report")
        return dict(opts, stop_reference=base.chi2_by_step())

    if workers == 1:
        refit_opts = opts
        for i, m in enumerate(models):
            results[i] = _job((dataset, m, window, init, refit_opts))
            bar.update()
            if base_first and i == 0:
                refit_opts = after_base(results[0], 0)
        bar.close()
        return results
    current = fit_pool._shared
    shared = current is not None and workers <= current[0]
    with nullcontext(current[1]) if shared else fit_pool._pool(workers) as pool:
        # submitted a worker's worth at a time, so that a speculative fit can go ahead of the queue
        queue = deque(range(len(models)))
        ahead: deque = deque()  # (key, model) of the speculative fits not started yet
        proposed: set = set()
        running: dict = {}  # future -> ("fit", i) | ("speculative", key)
        refit_opts = opts
        base_pending = base_first
        while queue or ahead or running:
            while len(running) < workers and (queue or ahead):
                if ahead:
                    key, m = ahead.popleft()
                    running[pool.submit(_job, (dataset, m, window, init, opts))] = ("speculative", key)
                else:
                    i = queue.popleft()
                    running[pool.submit(_job, (dataset, models[i], window, init,
                                               opts if i == 0 else refit_opts))] = ("fit", i)
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for f in done:
                kind, which = running.pop(f)
                if kind == "speculative":
                    speculation.results[which] = f.result()
                    continue
                results[which] = f.result()
                bar.update()
                if base_pending and which == 0:
                    base_pending = False
                    refit_opts = after_base(results[0], len(models) - len(queue) - 1)
                for key, m in (speculation.propose(list(results)) if speculation is not None else {}).items():
                    if key not in proposed:
                        proposed.add(key)
                        ahead.append((key, m))
    bar.close()
    return results


def wald_test(name: str, model: Model, refit: FitRecord, base: FitRecord | None = None) -> EffectTest:
    """Wald test of effect ``name`` in ``refit`` (which holds it) against its nominal value; with
    the ``base`` fit also the likelihood-ratio test of the same refit."""
    from scipy.stats import chi2

    e = get_effect(name)
    res = refit.result
    theta = np.asarray(res.effects[name][-1], dtype=float)
    theta0 = e.nominal_value(model.nominal)
    P = np.asarray(refit.effect_cov[name], dtype=float)
    d = theta - theta0
    W = float(d @ np.linalg.pinv(P, rcond=1e-12, hermitian=True) @ d)
    sig = np.sqrt(np.clip(np.diag(P), 0.0, None))
    ratio = sig / e.prior_sigma
    far = float(np.max(np.abs(d)) / e.prior_sigma)
    t = EffectTest(name=name, dof=e.dim, statistic=W, p_value=float(chi2.sf(W, e.dim)),
                   log10_p=log10_chi2_sf(W, e.dim), observable=bool(np.all(ratio < OBSERVABLE_RATIO)),
                   estimate=theta.tolist(), sigma=sig.tolist(), nominal=theta0.tolist(),
                   sigma_ratio=ratio.tolist(), chi2_per_dof=float(res.chi2_per_dof),
                   chi2_per_dof_ungated=refit.chi2_per_dof_ungated, gated_fraction=refit.gated_fraction,
                   seconds=refit.seconds, prior_sigmas_from_nominal=far,
                   plausible=bool(far <= PLAUSIBLE_PRIOR_SIGMAS))
    if base is not None:
        t.lr_statistic, t.lr_log10_p, t.lr_common_fraction = likelihood_ratio(
            base, refit, d, np.diag(np.asarray(e.prior_sigma, dtype=float) ** 2 * np.ones(e.dim)), P)
    return t


def likelihood_ratio(base: FitRecord, refit: FitRecord, d: np.ndarray, P0: np.ndarray,
                     P: np.ndarray) -> tuple[float, float, float]:
    """Likelihood-ratio test of the refit (effect added) against the base fit.

    The filter's log-likelihood is the sum over its innovations ν ~ N(0, S) (the prediction-error
    decomposition): −2 log p(z) = Σ (νᵀ S⁻¹ ν + log det S) + const. Both fits see the same
    measurements, but triangulation and the χ² gate can drop different landmarks, so the sum is
    taken over the innovations both fits produced (matched by feature id and images, or by the
    position stamp), gated or not. For the refit this is the *marginal* likelihood, the effect
    integrated over its prior N(θ₀, P₀); the maximized likelihood the LR test needs follows by
    Laplace's approximation (exact for a linear-Gaussian model, P₀ wide against the posterior P)::

        −2 log L(θ̂) = −2 log p(z) − log(det P₀ / det P) − dᵀ P₀⁻¹ d,     d = θ̂ − θ₀

    so ``LR = (−2 log p)_base − (−2 log p)_refit + log(det P₀/det P) + dᵀP₀⁻¹d ~ χ²(dim)`` when the
    effect is absent (nested models, Wilks). Returns ``(LR, log10 p, common fraction)``."""
    a, b = base.innovation_table(), refit.innovation_table()
    ia, ib, n_a = common_innovations(a, b)
    if not len(ia):
        return float("nan"), float("nan"), 0.0
    occam = float(np.linalg.slogdet(P0)[1] - np.linalg.slogdet(P)[1] + d @ np.linalg.solve(P0, d))
    lr = float(a.nll[ia].sum() - b.nll[ib].sum()) + occam
    return lr, log10_chi2_sf(max(lr, 0.0), len(d)), len(ia) / max(n_a, 1)


def predictive_gains(base: FitRecord, refit: FitRecord) -> tuple[float, float]:
    """``(all, second half)``: Σ over the innovations both fits used of the base's −2 log-likelihood minus
    the refit's (prediction-error decomposition; no Occam term: each innovation is out of sample), each d²
    capped at its χ²(dof) ``GAIN_CAP_QUANTILE`` (robust: outliers neither win nor lose a comparison)."""
    a, b = base.innovation_table(GAIN_CAP_QUANTILE), refit.innovation_table(GAIN_CAP_QUANTILE)
    ia, ib, _ = common_innovations(a, b)
    if not len(ia):
        return float("nan"), float("nan")
    key = a.key[ia]
    lm = key["kind"] == "landmark"
    last = key["c"]  # image the landmark was processed at
    split = np.median(last[lm]) if lm.any() else np.inf
    gain = a.nll[ia] - b.nll[ib]
    late = lm & (last > split)
    return float(gain.sum()), float(gain[late].sum()) if late.any() else float("nan")


@dataclass
class Corrections:
    """A refit's corrections (``corrections``): per observation (``key`` = feature id · 2³² + image,
    sorted) the correction ``delta`` = r − r_refit and the model's residual ``r`` (N, 2) [px]."""

    key: np.ndarray
    delta: np.ndarray
    r: np.ndarray


def corrections(base: FitRecord, refit: FitRecord) -> Corrections:
    """The refit's correction ``Δ = r − r_refit`` [px] and the model's residual ``r`` of every camera
    observation both fits processed, matched by (feature id, image) (pixel residuals at the predicted
    window, recording.py; residuals beyond ``OUTLIER_PX`` in either fit left out)."""
    from .residuals import OUTLIER_PX

    def obs(f):
        L = f.landmarks
        if len(L.residual_px) == 0:
            return np.zeros(0, np.int64), np.zeros((0, 2))
        fid = np.asarray(L.key)[np.asarray(L.landmark), 0] if len(L.key) else np.asarray(L.landmark)
        r = np.asarray(L.residual_px, dtype=float).reshape(-1, 2)
        ok = np.all(np.isfinite(r), axis=1) & (np.linalg.norm(r, axis=1) < OUTLIER_PX)
        key = (np.asarray(fid, dtype=np.int64)[ok] << 32) + np.asarray(L.image, dtype=np.int64)[ok]
        key, r = key[::-1], r[ok][::-1]
        key, last = np.unique(key, return_index=True)  # an observation recorded twice: its last record
        return key, r[last]

    (ka, ra), (kb, rb) = obs(base), obs(refit)
    key, ia, ib = np.intersect1d(ka, kb, assume_unique=True, return_indices=True)
    return Corrections(key, ra[ia] - rb[ib], ra[ia])


def _pairs(c) -> tuple[list, np.ndarray, np.ndarray]:
    """``(keys, Δ, r)`` of corrections given as :class:`Corrections` or as ``{key: (Δ, r)}``."""
    if isinstance(c, Corrections):
        return c.key, c.delta, c.r
    keys = list(c)
    return keys, np.array([c[k][0] for k in keys], dtype=float).reshape(-1, 2), \
        np.array([c[k][1] for k in keys], dtype=float).reshape(-1, 2)


def absorbed_share(corr_y, corr_x) -> float:
    """The share of what ``Y``'s refit explains of the model's residual that ``X``'s refit removes as
    well: ``Σ Δ_Y·Δ_X / Σ Δ_Y·r`` over the observations both hold (``corrections``, or dicts
    ``{key: (Δ, r)}``); NaN when ``Y`` explains nothing (``Σ Δ_Y·r ≤ 0``) or nothing is in common."""
    ky, dy, r = _pairs(corr_y)
    kx, dx, _ = _pairs(corr_x)
    if isinstance(corr_y, Corrections) and isinstance(corr_x, Corrections):
        _, iy, ix = np.intersect1d(ky, kx, assume_unique=True, return_indices=True)
    else:
        where = {k: i for i, k in enumerate(kx)}
        iy = np.array([i for i, k in enumerate(ky) if k in where], dtype=int)
        ix = np.array([where[ky[i]] for i in iy], dtype=int)
    if iy.size == 0:
        return float("nan")
    dy, r, dx = dy[iy], r[iy], dx[ix]
    den = float(np.sum(dy * r))
    return float(np.sum(dy * dx) / den) if den > 0 else float("nan")


def comparable_gain(t: EffectTest) -> bool:
    """Whether a refit's predictive gain can be compared with another's: both fits produced at least
    ``COMPARABLE_FRACTION`` of the model's innovations in common. A rolling-shutter refit schedules its
    landmarks at other images, and only 2–4 % of the model's innovations match (a camera clock drifting
    200 ppm, 20 s: 1.9 %), so its gain is a sum over a few of them: neither scaled up (× 50 it beat a time
    offset whose gain was 26× larger) nor taken as it is."""
    return bool(np.isfinite(t.predictive_gain) and np.isfinite(t.lr_common_fraction)
                and t.lr_common_fraction >= COMPARABLE_FRACTION)


def evidence_order(a: EffectTest, b: EffectTest) -> int:
    """Which of two recommended refits explains the data with the stronger evidence (< 0: ``a``): a refit that
    brings χ²/dof inside the band (``explains_data``) before one that does not; between two inside it the
    larger out-of-sample predictive gain when both are comparable (``comparable_gain``), else the stronger
    Wald test (the smaller log10 p); between two outside it the Wald test: there the model misfits grossly
    and the gain follows what each refit absorbs of it (real V1_01 with a hidden principal point or gyro
    scale: ordered by the gain, tangential_distortion and extrinsic_rotation headed; by the Wald test, the
    hidden effects). Never the refits' χ²/dof, whose third decimal is noise between two refits that reach the band
    (a clock drifting 200 ppm: time_offset 0.998 against rolling_shutter 0.999, gains +386 against +9.9) and
    which, outside the band, leaves out log det S (a refit whose extra parameter only widens S lowers it
    without explaining anything: real V1_01, a rolling shutter estimating t_r = 0.00001 ± 0.00012 s took
    χ²/dof 22.98 → 16.1)."""
    if bool(a.explains_data) != bool(b.explains_data):
        return -1 if a.explains_data else 1
    if a.explains_data and comparable_gain(a) and comparable_gain(b) and a.predictive_gain != b.predictive_gain:
        return -1 if a.predictive_gain > b.predictive_gain else 1
    la = a.log10_p if np.isfinite(a.log10_p) else 0.0
    lb = b.log10_p if np.isfinite(b.log10_p) else 0.0
    return int(la > lb) - int(la < lb)


def _evidence_sorted(tests: list[EffectTest]) -> list[EffectTest]:
    """Recommended findings by ``evidence_order``, then the others: inside the band first, then by Wald."""
    import functools

    rec = sorted((t for t in tests if t.recommended), key=functools.cmp_to_key(evidence_order))
    lp = lambda t: t.log10_p if np.isfinite(t.log10_p) else 0.0  # noqa: E731
    rest = sorted((t for t in tests if not t.recommended), key=lambda t: (not t.explains_data, lp(t)))
    return rec + rest


def group_findings(tests: list[EffectTest], base: FitRecord, refits: dict,
                   share: float | None = None) -> list[EffectTest]:
    """Set ``absorbed_by`` of every finding whose refit removes the same part of the model's residual as
    a head (a recommended finding) that explains the data better (module docstring, Grouping); returns
    the heads, best first. ``share``: ``ABSORB_SHARE`` unless given."""
    share = ABSORB_SHARE if share is None else share
    findings = _evidence_sorted([t for t in tests if t.finding and t.error is None and t.name in refits])
    delta = {t.name: corrections(base, refits[t.name]) for t in findings}
    heads: list[EffectTest] = []
    for t in findings:
        t.absorbed_by, t.absorbed_share = None, float("nan")
        best, best_share = None, -math.inf
        for h in heads:
            s = absorbed_share(delta[t.name], delta[h.name])
            if np.isfinite(s) and s > best_share:
                best, best_share = h, s
        if best is not None:
            t.absorbed_share = best_share
        if best is not None and best_share >= share:
            t.absorbed_by = best.name
        elif t.recommended:
            heads.append(t)  # only an effect that predicts the data better heads a group
    return heads


def noise_tests(base: FitRecord, pixel_noise: float, alpha: float | None = None) -> list[NoiseTest]:
    """The noise model's level and tails on the base fit's landmark innovations (module docstring)."""
    alpha = ALPHA if alpha is None else alpha  # at call time: rvio2_gtsam/options.py may rebind it
    from scipy.stats import binomtest, chi2

    lm = base.landmarks
    if len(lm.d2) == 0:
        return []
    d2, dof = np.asarray(lm.d2, float), np.asarray(lm.dof, int)
    med = chi2.median(dof)
    above = int(np.sum(d2 > med))
    level = binomtest(above, len(d2), 0.5)
    ratio = float(np.median(d2 / dof) / np.median(med / dof))
    sigma_wanted = float(pixel_noise * np.sqrt(max(ratio, 0.0)))
    sig_level = bool(level.pvalue < alpha)
    far = int(np.sum(d2 > chi2.ppf(TAIL_QUANTILE, dof)))
    tails = binomtest(far, len(d2), 1.0 - TAIL_QUANTILE, alternative="greater")
    sig_tails = bool(tails.pvalue < alpha)
    # with heavy tails the median-based σ (robust) and the σ the inliers want disagree: no σ to advise
    advice = (" The noise level is part of the misfit, but the innovations are heavy-tailed (below): the robust σ and "
              "the σ of the inliers disagree, so no single σ is advised; find the outliers first." if sig_level and sig_tails
              else f" The noise level is part of the misfit (refit with --pixel-noise {sigma_wanted:.3g} to see how much)."
              if sig_level else " Consistent with the model's level.")
    out = [NoiseTest("pixel_noise", float(above / len(d2)), float(level.pvalue),
                     math.log10(max(level.pvalue, 1e-300)), sigma_wanted, float(pixel_noise), sig_level,
                     (f"{100 * above / len(d2):.0f} % of the landmark innovations exceed the median of their χ² "
                      f"(50 % under the model): the innovations want a pixel σ of {sigma_wanted:.3g} px, the model "
                      f"has {pixel_noise:.3g} px." + advice))]
    out.append(NoiseTest("heavy_tails", float(far), float(tails.pvalue), math.log10(max(tails.pvalue, 1e-300)),
                         float(far / len(d2)), 1.0 - TAIL_QUANTILE, sig_tails,
                         f"{100 * far / len(d2):.1f} % of the landmarks lie beyond the {100 * TAIL_QUANTILE:g} % "
                         f"quantile of their χ² ({100 * (1 - TAIL_QUANTILE):.1f} % expected): "
                         + ("heavy tails — outlier tracks the gate and the robust losses must absorb; no candidate effect "
                            "removes them unless its refit also shrinks this fraction." if sig_tails else
                            "no heavy tails.")))
    return out


def verdict(tests: list[EffectTest], consistent: bool, unexplained: list | None = None) -> str:
    """One line: ``consistent``; ``add NAME`` (the first recommended finding that no other absorbs) when
    its refit explains the data (``explains_data``: χ²/dof inside the band); ``add NAME (explains part of
    the misfit)`` when it predicts the data better but leaves χ²/dof outside the band; otherwise
    ``no candidate explains the misfit`` — also when the base fit's misfit is localized somewhere that no
    recommended refit removes (``unexplained``, :func:`unexplained_locations`)."""
    rec = [t for t in tests if t.recommended and getattr(t, "absorbed_by", None) is None]
    if rec and unexplained:
        return "no candidate explains the misfit"
    if rec:
        if getattr(rec[0], "explains_data", True):
            return f"add {rec[0].name}"
        return f"add {rec[0].name} (explains part of the misfit)"
    if consistent:
        return "consistent"
    return "no candidate explains the misfit"


def diverged(base: FitRecord, refit: FitRecord) -> bool:
    """Whether a refit fits the data worse than the base fit. The refit's model contains the
    base model (the effect at its nominal value), so its best fit cannot be worse: a refit whose
    ungated χ²/dof exceeds the base's by more than ``DIVERGED_RATIO`` plus ``SAMPLING_SIGMAS`` sampling σ has left the region where
    the filter's linearization holds (seen with ``radial_distortion`` on clean data: 1.9 vs 1.0),
    and its Wald statistic means nothing. Such a test is reported but is never a finding."""
    c0, d0 = base.chi2_ungated
    c1, d1 = refit.chi2_ungated
    if d0 == 0 or d1 == 0:
        return True
    return c1 / d1 > DIVERGED_RATIO * c0 / d0 + SAMPLING_SIGMAS * math.sqrt(2.0 / min(d0, d1))


def rank(tests: list[EffectTest]) -> list[EffectTest]:
    """Groups (a head, then the findings it absorbs, ``absorbed_by``); between heads: recommended first
    (``evidence_order``), then observable, then healthy
    refits before diverged ones, then plausible estimates before implausible ones, then smallest p
    (log10_p), then the best refit (ungated χ²/dof)."""
    def key(t):
        failed = t.error is not None
        lp = t.log10_p if np.isfinite(t.log10_p) else (0.0 if failed else -math.inf)
        cd = t.chi2_per_dof_ungated if np.isfinite(t.chi2_per_dof_ungated) else math.inf
        return (not t.recommended, failed, not t.observable, t.diverged, not t.plausible, round(lp, 6), cd)

    ordered = sorted(tests, key=key)
    rec = [t for t in ordered if t.recommended]
    ordered = _evidence_sorted(rec) + [t for t in ordered if not t.recommended]
    names = {t.name for t in ordered}
    heads = [t for t in ordered if getattr(t, "absorbed_by", None) not in names]
    out = []
    for h in heads:
        out.append(h)
        out.extend(t for t in ordered if getattr(t, "absorbed_by", None) == h.name)
    return out


def run_effect_tests(dataset, model: Model, window: int = 15, init: str = "auto", workers: int | None = None,
                 options: dict | None = None, alpha: float | None = None, progress: bool = False,
                 base: FitRecord | None = None, speculation: Speculation | None = None) -> Candidates:
    """The base fit and one refit per candidate effect (in parallel), tested and ranked.
    ``speculation``: fits to start early (:class:`Speculation`), its ``propose`` called with
    ``(base or None, {effect: refit or None})``."""
    alpha = ALPHA if alpha is None else alpha  # at call time: rvio2_gtsam/options.py may rebind it
    t0 = time.perf_counter()
    names, skipped = candidate_effects(model)
    models = [model.with_effect(n) for n in names]
    given = base
    spec = {}  # run_fits's speculation, its results list read as (base, {effect: refit})
    if speculation is not None:
        def propose(res):
            b, rest = (res[0], res[1:]) if given is None else (given, res)
            return speculation.propose(b, dict(zip(names, rest)))

        spec = {"speculation": Speculation(propose, speculation.results)}
    if base is None:
        fits = run_fits(dataset, [model] + models, window, init, workers, options, progress, base_first=True,
                        say=_say if progress else None, **spec)
        base, fits = fits[0], fits[1:]
    else:
        ref = base.chi2_by_step()
        fits = run_fits(dataset, models, window, init, workers, dict(options or {}, stop_reference=ref), progress,
                        **spec)
    if isinstance(base, str):
        from ..errors import DataError

        raise DataError(dataset.root, f"the fit of the model failed, so no candidate can be tested: {base}")
    from ..estimator.coverage import check_camera_used
    from ..estimator.fit_check import failure_reasons

    check_camera_used(dataset, base.result)  # a camera data set whose camera gave the fit nothing
    failed = failure_reasons(base.result)
    if failed:  # a failed fit's residuals say nothing about a missing effect
        from ..errors import DataError

        raise DataError(dataset.root, f"the fit of the model failed ({'; '.join(failed)}), so no candidate is "
                                      "tested: a missing effect cannot be told on it; fix the start or the noise model first")
    refits, tests = {}, []
    for name, f in zip(names, fits):
        if isinstance(f, RefitDiverged):  # the estimate and σ where it stopped, no test
            e = get_effect(name)
            est, sig = f.effects.get(name, ([], []))
            ratio = np.asarray(sig, dtype=float) / e.prior_sigma if len(sig) else np.zeros(0)
            tests.append(EffectTest(name=name, dof=e.dim, error=str(f), diverged=True, stopped_at=f.fraction,
                                    observable=bool(ratio.size and np.all(ratio < OBSERVABLE_RATIO)),  # one rule
                                    seconds=f.seconds, estimate=list(est), sigma=list(sig),
                                    nominal=e.nominal_value(model.nominal).tolist(),
                                    sigma_ratio=ratio.tolist(),
                                    chi2_per_dof_ungated=f.chi2_per_dof))
            continue
        if isinstance(f, str):
            tests.append(EffectTest(name=name, dof=get_effect(name).dim, error=f))
            continue
        refits[name] = f
        t = wald_test(name, model, f, base=base)
        t.diverged = diverged(base, f)
        tests.append(t)
    threshold = decision_threshold(alpha, len(names))
    for t in tests:
        t.finding = bool(t.error is None and t.observable and not t.diverged and t.p_value < threshold)
    from ..estimator.run import ate_against_groundtruth
    from ..evaluation.metrics import ate_comparison

    ate0 = ate_against_groundtruth(base.result, dataset)  # None without ground truth
    for t in tests:
        if t.error is not None:
            continue
        t.predictive_gain, t.predictive_gain_late = predictive_gains(base, refits[t.name])
        a = ate_against_groundtruth(refits[t.name].result, dataset)  # once per refit: its ATE and the comparison
        t.ate_m = None if a is None else float(a.rmse_m)
        if ate0 is not None and ate0.rmse_m > 0 and a is not None:
            t.ate_ratio = float(t.ate_m / ate0.rmse_m)
            t.ate_p = ate_comparison(ate0, a, ATE_BLOCKS).p
        t.recommended = is_recommended(t)
    band = consistency_band(base.chi2_ungated[1])
    for t in tests:
        # below the band counts: the refit removed the misfit, and the rest is a pixel σ assumed too large
        # (measured while the misfit was in the residuals); the report says so
        t.explains_data = bool(t.error is None and not t.diverged and t.chi2_per_dof_ungated <= band[1])
    location = locate_misfit(dataset, model, base, refits, tests, alpha)
    for t in tests:
        if t.error is None and t.name in refits:
            t.excess_removed = excess_removed(base, refits[t.name])
    demote_not_needed(tests, base, band, location)
    group_findings(tests, base, refits)
    consistent = is_consistent(base, tests, band, location)
    ranked = rank(tests)
    left = unexplained_locations(location, ranked)
    demote_leaving(ranked, left)
    return Candidates(model, base, refits, ranked, alpha, threshold, band, consistent, skipped,
                      time.perf_counter() - t0, noise_tests(base, model.pixel_noise, alpha),
                      verdict(ranked, consistent, left), location, left)


def is_consistent(base: FitRecord, tests: list, band: tuple, location=None) -> bool:
    """The data agree with the model: no effect recommended, the base fit's ungated χ²/dof inside the band
    and its residuals without a significant location (misfit_location): a misfit that lives in a few
    hundred of 56 000 observations (the corners of a lens the model does not hold) moves the χ²/dof far
    less than the band's width."""
    c = base.chi2_per_dof_ungated
    return (not any(t.recommended for t in tests)) and bool(band[0] <= c <= band[1]) \
        and not (location is not None and location.localized)


def locate_misfit(dataset, model: Model, base: FitRecord, refits: dict, tests: list, alpha: float | None = None):
    """Where the base fit's misfit lives (misfit_location.locate), what structure each refit leaves
    (``EffectTest.misfit_location``) and whether it removes each of the base's locations
    (``EffectTest.removes``). Returns the base's MisfitLocation."""
    alpha = ALPHA if alpha is None else alpha  # at call time: rvio2_gtsam/options.py may rebind it
    from .misfit_location import locate, removes

    camera = model.nominal.camera if dataset.images is not None else None
    t_img = np.asarray(dataset.images.t_ns, dtype=float) * 1e-9 if dataset.images is not None else np.zeros(0)
    t0 = float(t_img[0]) if len(t_img) else float(dataset.imu.t_ns[0]) * 1e-9  # CONVENTIONS §6: since the first image
    location = locate(base, camera, t_img, t0, alpha)
    if camera is not None:
        from .misfit_location import excess_peak

        location.peak = excess_peak(base, t_img, t0)
    for t in tests:
        if t.error is None and t.name in refits:
            t.misfit_location = locate(refits[t.name], camera, t_img, t0, alpha)
            t.removes = [removes(refits[t.name], loc, camera, t_img, t0, t.misfit_location)
                         for loc in location.locations]
    return location


def excess_removed(base: FitRecord, refit: FitRecord) -> float:
    """The share of the base fit's excess ungated χ²/dof, ``c₀ − 1``, that the refit removes:
    ``(c₀ − c₁) / (c₀ − 1)``; NaN when the base has no excess (``c₀ ≤ 1``)."""
    c0, c1 = base.chi2_per_dof_ungated, refit.chi2_per_dof_ungated
    if not (np.isfinite(c0) and np.isfinite(c1)) or c0 <= 1.0:
        return float("nan")
    return float((c0 - c1) / (c0 - 1.0))


def demote_not_needed(tests: list, base: FitRecord, band: tuple, location=None, share: float | None = None) -> None:
    """Significant, not needed (module docstring): when the base fit's ungated χ²/dof is inside ``band`` and
    its misfit has no location, a recommended test whose refit removes less than ``share`` (``NEEDED_SHARE``)
    of the base's excess χ²/dof (``excess_removed``; none when the base has no excess) is not recommended
    (``not_needed``)."""
    share = NEEDED_SHARE if share is None else share  # at call time: rvio2_gtsam/options.py may rebind it
    c0 = base.chi2_per_dof_ungated
    if not (band[0] <= c0 <= band[1]) or (location is not None and location.localized):
        return
    for t in tests:
        if t.recommended and not (np.isfinite(t.excess_removed) and t.excess_removed >= share):
            t.recommended, t.not_needed = False, True


def demote_leaving(tests: list, unexplained: list) -> None:
    """A recommended head whose refit leaves an unexplained location is not recommended (``leaves_misfit``):
    a χ²/dof inside the band is not an explanation when the structure is still there (a lens beyond the model's:
    gyro_intrinsics recommended for χ²/dof 1.002 → 1.001 while the radial residual at the corners stayed)."""
    if not unexplained:
        return
    for t in tests:
        if t.recommended and getattr(t, "absorbed_by", None) is None:
            t.recommended, t.leaves_misfit = False, True


def unexplained_locations(location, tests: list) -> list:
    """The base fit's locations that no recommended head's refit removes (``EffectTest.removes``), each with
    the refit that removes most of it (any refit that ran to its end; None when none has data there) and its
    share: ``[(Location, nearest, share)]``. A candidate explains a localized misfit only if its refit
    removes the structure there, not when its χ²/dof moves inside the band."""
    if location is None or not location.localized:
        return []
    heads = [t for t in tests if t.recommended and getattr(t, "absorbed_by", None) is None]
    out = []
    for i, loc in enumerate(location.locations):
        if any(len(h.removes) > i and h.removes[i][0] for h in heads):
            continue
        ran = [(t.removes[i][1], t.name) for t in tests if len(t.removes) > i and np.isfinite(t.removes[i][1])]
        share, nearest = max(ran) if ran else (float("nan"), None)
        out.append((loc, nearest, share))
    return out


def _say(line: str) -> None:
    import sys

    print(line, file=sys.stderr, flush=True)


def is_recommended(t: EffectTest) -> bool:
    """A finding that is plausible, predicts the data better (all of it and its second half) and whose
    ATE is not significantly worse (module docstring, Recommendation)."""
    return bool(t.finding and t.plausible and t.predictive_gain > 0 and not (t.predictive_gain_late <= 0)
                and not ate_worse(t))


def ate_worse(t: EffectTest) -> bool:
    """The refit's ATE is worse than the base fit's, by more than ``ATE_TOLERANCE`` and by more than
    chance (the paired batch-means test of evaluation.metrics.ate_comparison, one-sided p below
    ``ATE_ALPHA``); where that test cannot be made (too few poses) the ratio alone decides."""
    if not (np.isfinite(t.ate_ratio) and t.ate_ratio > ATE_TOLERANCE):
        return False
    return not (np.isfinite(t.ate_p) and t.ate_p >= ATE_ALPHA)
