"""Constant or drifting? The diagnosis's test of an effect the model holds as a constant
(docs/effects.md, drifting effects; docs/diagnosis.md).

For an effect held as a constant in a fit ``C`` (the verdict's refit, or the base fit for an effect
the model holds), refit the same model with the effect as a random walk of density ``q``
(``Model.with_walk``) for the densities of :func:`test_densities`, and compare the fits' predictive
log-likelihoods (the prediction-error decomposition over the innovations both fits produced,
:func:`effect_tests.predictive_gains`, robustly capped): both are marginal likelihoods of the same
data with the effect integrated over the same prior, differing only in the walk's density, so the
gain ``G = (−2 log L)_C − (−2 log L)_W`` is a likelihood-ratio statistic of one hyper-parameter at
the boundary (``q = 0``): under a constant effect ``P(G > c) = ½ P(χ²₁ > c)``. The effect drifts
when the best density's gain exceeds ``c = χ²₁ quantile at 1 − 2α/n`` (``n`` densities, Bonferroni).

The test needs a model that otherwise fits: a random walk absorbs misfit of any kind that varies
in time, so when the constant fit's ungated χ²/dof is above the consistency band the answer is
"inconclusive" (on the real V1_01, χ²/dof 22, the recorded time offset would otherwise "drift" with a
gain of 946: docs/results/real_plugins.md), and the walks are not fitted at all: their gain could
not be read (on real data, where no refit reaches the band, this saves the diagnosis two fits).

Beside the walks, a **linear drift** (``Model.with_drift``: the effect's rate θ̇ estimated, a camera clock's
ppm, a bias ramp) is fitted and scored the same way. The rate nests the constant at θ̇ = 0, an interior
point, so its gain is at most a likelihood ratio of one parameter: ``P(G > c) ≤ P(χ²₁ > c)``; its
threshold is that quantile at ``α / n``. ``n`` counts the walk densities and the linear drift (Bonferroni
over all alternatives), and the kind with the larger gain above its threshold is the answer: ``kind`` ∈
constant / linear / walk.

The densities are scaled to what the data can tell: ``q = f σ_C / √T`` with ``σ_C`` the constant
fit's posterior σ (mean over the components), ``T`` the fit's duration and ``f`` in
``DENSITY_FACTORS``: walks whose spread over the run is 10 and 100 times the constant's σ.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import timebase
from ..estimator.model import Model
from . import effect_tests
from .effect_tests import ALPHA, Speculation, consistency_band, diverged, predictive_gains
from .recording import FitRecord

DENSITY_FACTORS = (10.0, 100.0)  # the walk's spread over the run, in units of the constant fit's σ


@dataclass
class DriftTest:
    """One effect tested for drift: ``drifting`` when a walk of ``density`` predicts the data
    better than the constant by ``gain`` > ``threshold``."""

    name: str
    held: str  # "held" (the model holds it) or "added" (the verdict's effect)
    densities: list
    gains: list  # per density (NaN: the walk fit failed)
    threshold: float
    drifting: bool
    density: float | None  # the best density (when drifting)
    constant: dict = field(default_factory=dict)  # t_s, estimate, sigma per step of the constant fit
    walk: dict = field(default_factory=dict)  # the same of the best walk fit
    constant_chi2_per_dof: float = float("nan")
    walk_chi2_per_dof: float = float("nan")
    conclusive: bool = True  # the constant fit's χ²/dof is not above the consistency band
    band_high: float = float("nan")
    kind: str = "constant"  # "constant" | "linear" | "walk": the time variation the data choose
    linear_gain: float = float("nan")  # the linear drift's predictive gain over the constant
    linear_threshold: float = float("nan")
    rate: list | None = None  # the linear drift's rate [unit/s] and its σ (kind "linear")
    rate_sigma: list | None = None
    linear: dict = field(default_factory=dict)  # the linear fit's series (t_s, estimate, sigma)
    fit: object = None  # the chosen drifting fit (FitRecord; kind linear or walk), for the misfit's location

    @property
    def words(self) -> str:
        if not self.conclusive:
            return (f"{self.name}: inconclusive: the model holding it constant does not fit the data (χ²/dof "
                    f"{self.constant_chi2_per_dof:.3g} above the band's {self.band_high:.3g}), and a random walk would "
                    "absorb misfit of any kind, so none was fitted; find the misfit first")
        if self.kind == "linear":
            return (f"{self.name} drifts linearly at {rate_words(self.name, self.rate, self.rate_sigma)}: a linear drift "
                    f"predicts the data better than a constant (−2 log-likelihood lower by {self.linear_gain:.1f} > "
                    f"{self.linear_threshold:.1f}) and better than a random walk; hold it with --drift {self.name}")
        best = int(np.nanargmax(self.gains)) if np.any(np.isfinite(self.gains)) else None
        if best is None:
            return f"{self.name}: the random-walk refits failed; constant assumed"
        g, q = self.gains[best], self.densities[best]
        lin = (f"; a linear drift gains {self.linear_gain:.1f} (threshold {self.linear_threshold:.1f})"
               if np.isfinite(self.linear_gain) else "")
        if self.drifting:
            return (f"{self.name} drifts: a random walk of {q:.2g} per √s predicts the data better than a constant "
                    f"(−2 log-likelihood lower by {g:.1f} > {self.threshold:.1f}); hold it with --walk {self.name}={q:.2g}")
        return (f"{self.name} is constant: no random walk predicts the data better (best gain {g:.1f} ≤ "
                f"{self.threshold:.1f}, at {q:.2g} per √s){lin}")

    @property
    def option(self) -> str | None:
        """The command-line option that holds the effect as the data choose (None: constant)."""
        if self.kind == "linear":
            return f"--drift {self.name}"
        if self.kind == "walk" and self.density is not None:
            return f"--walk {self.name}={self.density:.2g}"
        return None


def rate_words(name: str, rate, sigma) -> str:
    """A linear drift's rate ± 1σ in words: a time's rate in ppm (s per s × 10⁶), others in the effect's unit per second."""
    from factors.effects import get_effect

    from .words import fmt_pm

    unit = get_effect(name).units
    if unit == "s":
        return ", ".join(f"{fmt_pm(1e6 * r, 1e6 * s)} ppm" for r, s in zip(rate, sigma))
    return ", ".join(fmt_pm(r, s) for r, s in zip(rate, sigma)) + (f" {unit}/s" if unit else " per s")


def test_densities(fit_c: FitRecord, name: str) -> list[float]:
    """The walk densities tried (module docstring)."""
    res = fit_c.result
    sigma = float(np.mean(np.asarray(res.effect_sigmas[name][-1], dtype=float)))
    T = max((int(res.t_ns[-1]) - int(res.t_ns[0])) * 1e-9, 1e-3)
    return [float(f * sigma / np.sqrt(T)) for f in DENSITY_FACTORS]


def drift_threshold(n_densities: int, alpha: float | None = None) -> float:
    """``c`` with ``½ P(χ²₁ > c) = α / n``: the boundary mixture's quantile, Bonferroni over the densities."""
    alpha = ALPHA if alpha is None else alpha  # at call time: rvio2_gtsam/options.py may rebind it
    from scipy.stats import chi2  # here: the report's figures unpickle this module's types on the workers

    return float(chi2.isf(2.0 * alpha / n_densities, 1))


def linear_threshold(n_alternatives: int, alpha: float | None = None) -> float:
    """``c`` with ``P(χ²₁ > c) = α / n``: a linear drift's rate is an interior parameter (module docstring)."""
    alpha = ALPHA if alpha is None else alpha  # at call time: rvio2_gtsam/options.py may rebind it
    from scipy.stats import chi2

    return float(chi2.isf(alpha / n_alternatives, 1))


def _series(fit: FitRecord, name: str, t0_ns: int) -> dict:
    res = fit.result
    return {"t_s": ((res.t_ns - t0_ns) * 1e-9).tolist(), "estimate": np.asarray(res.effects[name]).tolist(),
            "sigma": np.asarray(res.effect_sigmas[name]).tolist()}


MAX_SPECULATED = 2  # effects whose walks walk_speculation starts before the verdict is known


def conclusive(fit_c: FitRecord, band: tuple[float, float] | None = None) -> tuple[bool, float]:
    """Whether a drift test on the constant fit ``fit_c`` can conclude (its ungated χ²/dof not above
    the band: ``band``, default effect_tests.consistency_band of its dof), and the band's upper bound."""
    hi = (band or consistency_band(max(int(fit_c.chi2_ungated[1]), 1)))[1]
    return bool(fit_c.chi2_per_dof_ungated <= hi), float(hi)


def walk_speculation(model: Model) -> Speculation:
    """The walk refits of :func:`drift_tests`, started while the effect tests still run
    (effect_tests.Speculation), keyed ``(effect, "held"|"added", density)`` as drift_tests looks
    them up: once the base fit is done and inside the consistency band, those of every constant
    effect the model holds (certain: they need only the base fit); once a refit is done that brings
    a base fit above the band inside it (not diverged), those of its effect: the likely verdict. At
    most ``MAX_SPECULATED`` such effects, the best χ²/dof first; a wrong guess costs their fits'
    time, never a result (drift_tests fits what it does not find)."""
    added: list[str] = []

    def propose(base, refits: dict) -> dict:
        if not isinstance(base, FitRecord):
            return {}
        band = consistency_band(base.chi2_ungated[1])  # the diagnosis's band (Candidates.band)
        if conclusive(base, band)[0]:  # held effects: drift_tests fits their walks only then
            held = [n for n in model.effects if n not in model.walks and n not in model.drifts]
            out = {(n, "held", q): model.with_walk(n, q) for n in held for q in test_densities(base, n)}
            return out | {(n, "held", "linear"): model.with_drift(n) for n in held}
        inside = sorted((f.chi2_per_dof_ungated, n) for n, f in refits.items()
                        if isinstance(f, FitRecord) and conclusive(f, band)[0] and not diverged(base, f))
        for _, n in inside:
            if n not in added and len(added) < MAX_SPECULATED:
                added.append(n)
        out = {(n, "added", q): model.with_effect(n).with_walk(n, q) for n in added for q in test_densities(refits[n], n)}
        return out | {(n, "added", "linear"): model.with_effect(n).with_drift(n) for n in added}

    return Speculation(propose)


def drift_tests(dataset, items: list[tuple[str, str, Model, FitRecord]], window: int, init: str,
                workers: int | None = None, options: dict | None = None, progress: bool = False,
                band: tuple[float, float] | None = None, precomputed: dict | None = None) -> list[DriftTest]:
    """``items``: ``(effect, "held"|"added", the constant fit's model, the constant fit)``; all walk
    refits of all items run together on ``workers`` processes. ``band``: the consistency band of the
    ungated χ²/dof (effect_tests.consistency_band; default from each constant fit's dof).
    ``precomputed``: walk refits already done, ``{(effect, held, density): fit}``
    (:func:`walk_speculation`): those are not fitted again."""
    # a constant fit outside the band: inconclusive whatever a walk gains, so no walk is fitted
    plans = [(name, held, model, fit_c, test_densities(fit_c, name), *conclusive(fit_c, band))
             for name, held, model, fit_c in items]
    fits = dict(precomputed or {})  # (effect, held, density | "linear") -> walk or linear fit
    todo = {(name, held, q): model.with_walk(name, q)
            for name, held, model, _, qs, ok, _ in plans if ok for q in qs if (name, held, q) not in fits}
    todo.update({(name, held, "linear"): model.with_drift(name)
                 for name, held, model, _, _, ok, _ in plans if ok and (name, held, "linear") not in fits})
    # looked up at call time (not bound at import): tests replace effect_tests.run_fits with fakes
    if todo:
        fits.update(zip(todo, effect_tests.run_fits(dataset, list(todo.values()), window, init, workers, options,
                                                    progress=progress)))
    out = []
    t0 = timebase.origin(dataset)[0]  # the report's one time axis
    for name, held, model, fit_c, qs, is_conclusive, hi in plans:
        walks = [fits.get((name, held, q)) if is_conclusive else None for q in qs]
        gains = []
        for w in walks:
            if isinstance(w, FitRecord):
                gain, _ = predictive_gains(fit_c, w)
                gains.append(float(gain))
            else:
                gains.append(float("nan"))
        n_alt = len(qs) + 1  # the walks and the linear drift
        c = drift_threshold(n_alt)
        c_lin = linear_threshold(n_alt)
        lin = fits.get((name, held, "linear")) if is_conclusive else None
        g_lin = float(predictive_gains(fit_c, lin)[0]) if isinstance(lin, FitRecord) else float("nan")
        finite = [g for g in gains if np.isfinite(g)]
        best = int(np.nanargmax(gains)) if finite else None
        walk_ok = bool(is_conclusive and best is not None and gains[best] > c)
        lin_ok = bool(is_conclusive and np.isfinite(g_lin) and g_lin > c_lin)
        kind = ("linear" if lin_ok and (not walk_ok or g_lin >= gains[best]) else "walk" if walk_ok else "constant")
        t = DriftTest(name, held, qs, gains, c, kind != "constant", qs[best] if kind == "walk" else None,
                      constant=_series(fit_c, name, t0), constant_chi2_per_dof=fit_c.chi2_per_dof_ungated,
                      conclusive=is_conclusive, band_high=hi, kind=kind, linear_gain=g_lin, linear_threshold=c_lin)
        if best is not None:
            t.walk = _series(walks[best], name, t0)
            t.walk_chi2_per_dof = walks[best].chi2_per_dof_ungated
        if isinstance(lin, FitRecord):
            t.linear = _series(lin, name, t0)
            r = lin.result.extra.get("effect_rates", {}).get(name)
            if r is not None:
                t.rate, t.rate_sigma = list(r["rate"]), list(r["sigma"])
        t.fit = lin if kind == "linear" else walks[best] if kind == "walk" else None
        out.append(t)
    return out


def drift_figure(tests: list[DriftTest], truth_variations: dict | None, path, origin: str = "the first image") -> str:
    """``drift.png``: per tested effect (first component), the constant fit's estimate ±1σ over time
    and the best random-walk fit's, with the truth when truth.json has it (its times on the same axis,
    ``origin``: timebase)."""
    from pathlib import Path

    from factors.effects import get_effect

    from .figures import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, len(tests), figsize=(6.5 * len(tests), 3.8), squeeze=False)
    for ax, t in zip(axes[0], tests):
        unit = get_effect(t.name).units
        lo, hi = [], []  # the axis: the converged part (σ within 4× its final value), as in estimate.png
        for series, label, col in ((t.constant, "held constant", "C0"), (t.linear, "held as a linear drift", "C2"),
                                   (t.walk, "held as a random walk", "C1")):
            if not series:
                continue
            ts = np.asarray(series["t_s"])
            v = np.asarray(series["estimate"])[:, 0]
            s = np.asarray(series["sigma"])[:, 0]
            ax.plot(ts, v, color=col, lw=1.0, label=label)
            ax.fill_between(ts, v - s, v + s, color=col, alpha=0.2, lw=0)
            ok = s <= 4.0 * np.max(s[-max(1, len(s) // 10):])
            lo.append(np.min((v - s)[ok]))
            hi.append(np.max((v + s)[ok]))
        tv = (truth_variations or {}).get(t.name)
        if tv:
            ax.plot(tv["t_s"], np.asarray(tv["value"])[:, 0], "k--", lw=0.8, label="truth")
            lo.append(np.min(np.asarray(tv["value"])[:, 0]))
            hi.append(np.max(np.asarray(tv["value"])[:, 0]))
        if lo:
            pad = 0.1 * (max(hi) - min(lo)) + 1e-12
            ax.set_ylim(min(lo) - pad, max(hi) + pad)
        e = get_effect(t.name)
        ax.set_xlabel(timebase.label(origin))
        ax.set_ylabel(f"{e.params[0]} [{unit or 'dimensionless'}]"
                      + (f"\n(the first of {t.name}'s {e.dim} parameters)" if e.dim > 1 else ""), fontsize=8)
        if t.conclusive:
            best = np.nanmax(t.gains) if np.any(np.isfinite(t.gains)) else float("nan")
            verdict = {"linear": "drifts linearly", "walk": "drifts (a random walk)"}.get(t.kind, "constant")
            ax.set_title(f"{t.name}: {verdict} (gain: linear {t.linear_gain:.1f} / {t.linear_threshold:.1f}, "
                         f"walk {best:.1f} / {t.threshold:.1f})", fontsize=9)
        else:
            ax.set_title(f"{t.name}: inconclusive\n(the model holding it constant does not fit: no drift fitted)",
                         fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle("Constant or drifting? Estimate ±1σ: held constant, linear, a random walk", fontsize=10)
    save_figure(fig, path)
    return Path(path).name
