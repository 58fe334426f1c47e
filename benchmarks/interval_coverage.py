"""Coverage of the 95 % intervals of the full-curve fits (issue 16's bar: 90–98 %), on curves
drawn from each model the fit knows and fitted with that model.

For every model of ``--models`` that both ``dichroma.fit`` and
``dichroma.models.reflection.reproduce`` know (a model ``reproduce`` would draw as the
Torrance–Sparrow lobe is skipped, saying so), ``--points`` (1000) points of ``--bands`` bands are
drawn at random parameters: ``Rd`` uniform in 0.05–0.8 per band, σ uniform in 3–20° (the
microfacet models: ``m = radians(σ)``), τ uniform in −15…15°; a lobe with a free magnitude
(Torrance–Sparrow, F = 1) gets ``Rs`` log-uniform in 0.1–3, a lobe whose magnitude is
``F(n)`` (microfacet, and any model whose curve ``reproduce`` does not scale with ``rs``) gets
``n`` uniform in 1.3–2.0 and the true ``Rs`` is ``F(n, 0°)``, as the fit reports it. ``two-lobe``
adds to that Torrance–Sparrow lobe (σ then uniform in 3–10°) a broad one: σ₂ = σ × U(2.5, 4),
``Rs₂`` = ``Rs`` × U(0.05, 0.3), the broad lobe's magnitude relative to the narrow one's peak
within the range the fit's own start assumes. ``coloured`` (joint fits alone) draws each band's
``Rs`` log-uniform in 0.1–3 under one shared σ and τ, and its ``Rs`` interval is per band. Gaussian
noise of SD ``--noise`` (0.01: 1 % of a white's reading) is added; in the *clipped* half the
top of each highlight is then clipped (the ceiling at ``Rd + (1 − L)·(peak − Rd)`` per band,
``L`` uniform in 0.3–0.9) and flagged saturated, the *unclipped* half has no ceiling.

Each set is fitted with the model it was drawn from (``--fit-model NAME``: with that one
instead, e.g. ``auto`` once it exists), by every method of ``--methods`` (nonlinear,
censored), per band and jointly (``--modes``), with the true ``normal_tilt`` (``--tilt given``, default) or without
(``--tilt free``), and with ``noise_sd`` the SD drawn. The interval of a parameter is its
``<name>_interval`` field where the fit result has one (today ``refractive_index_interval``:
the 95 % interval of n), else the estimate ± 1.96 × its ``<name>_sd``. Parameters: ``Rd``
(every band), ``Rs``, σ, n (where the model has it) and τ (with ``--tilt free``, once the fit
reports ``normal_tilt_sd``), and ``Rs₂``, σ₂ of the broad lobe (two-lobe). Coverage is the share
of fits whose interval holds the truth,
over the fits whose estimate and interval are finite (``--ok-only``: and whose status is OK);
the share without one is shown beside it.

Run: ``PYTHONPATH=src python benchmarks/interval_coverage.py [--models
torrance-sparrow,microfacet,ggx,two-lobe,coloured] [--methods nonlinear,censored] [--modes per_band,joint] [--points
1000] [--tilt given|free] [--quick]``. It prints; it asserts nothing. (Not ``coverage.py``: a
module of that name in ``benchmarks/`` would shadow the ``coverage`` package that Numba imports,
and break every benchmark run from this folder.)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import dichroma  # noqa: E402
from dichroma.fitting import api  # noqa: E402
from dichroma.models.reflection import fresnel, reproduce  # noqa: E402
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE as INC  # noqa: E402
from issue16_common import OK, bar, header, parse_list, print_table, status_shares  # noqa: E402

#: Parameter label → the FitResult field of its estimate.
PARAMETERS = {
    "Rd": "diffuse_reflectance",
    "Rs": "specular_reflectance",
    "σ": "roughness",
    "n": "refractive_index",
    "τ": "normal_tilt",
    "Rs₂": "specular_reflectance_2",
    "σ₂": "roughness_2",
}
#: Models drawn here by their own recipe (see the module docstring), not through ``model_kind``'s probe.
OWN_KINDS = ("two-lobe", "coloured")
Z95 = 1.959963984540054
BAR = (0.90, 0.98)


def model_kind(model):
    """``"free"`` (a lobe of free magnitude Rs), ``"fresnel"`` (magnitude F(n)), the model's own
    name for :data:`OWN_KINDS`, or a reason
    the model cannot be drawn here."""
    if model not in api.MODELS:
        return f"dichroma.fit does not know model {model!r} (knows {', '.join(api.MODELS)})"
    if model in OWN_KINDS:
        return model
    probe = dict(normal_tilt=0.0)
    try:
        one = reproduce(INC, 0.3, 1.0, 10.0, n=1.5, model=model, **probe)
        two = reproduce(INC, 0.3, 2.0, 10.0, n=1.5, model=model, **probe)
        ts = reproduce(INC, 0.3, 1.0, 10.0, n=1.5, model="torrance-sparrow", **probe)
    except Exception as exc:  # a model reproduce needs more parameters for (two lobes, ...)
        return f"reproduce cannot draw model {model!r} from (rd, rs, sigma, n): {exc}"
    if model != "torrance-sparrow" and np.allclose(one, ts):
        return f"reproduce draws model {model!r} as the Torrance–Sparrow lobe: not drawn"
    return "fresnel" if np.allclose(one, two) else "free"


def draw(model, kind, points, bands, noise, clipped, rng):
    """Curves (N, B, J) of random parameters, with their truth; see the module docstring."""
    rd = rng.uniform(0.05, 0.8, (points, bands))
    sigma = rng.uniform(3.0, 10.0 if kind == "two-lobe" else 20.0, points)
    tau = rng.uniform(-15.0, 15.0, points)
    extra = {}
    if kind == "two-lobe":
        rs = np.exp(rng.uniform(np.log(0.1), np.log(3.0), points))
        n = np.full(points, np.nan)
        sigma2, rs2 = sigma * rng.uniform(2.5, 4.0, points), rs * rng.uniform(0.05, 0.3, points)
        clean = reproduce(
            INC, rd, rs[:, None], sigma[:, None], model="two-lobe", normal_tilt=tau[:, None],
            rs2=rs2[:, None], sigma2=sigma2[:, None],
        )  # fmt: skip
        truth_rs, extra = rs, {"Rs₂": rs2, "σ₂": sigma2}
    elif kind == "coloured":
        truth_rs = np.exp(rng.uniform(np.log(0.1), np.log(3.0), (points, bands)))
        n = np.full(points, np.nan)
        clean = reproduce(INC, rd, truth_rs, sigma[:, None], model="torrance-sparrow", normal_tilt=tau[:, None])
    elif kind == "free":
        rs = np.exp(rng.uniform(np.log(0.1), np.log(3.0), points))
        n = np.full(points, np.nan)
        clean = reproduce(INC, rd, rs[:, None], sigma[:, None], model=model, normal_tilt=tau[:, None])
        truth_rs = rs
    else:
        n = rng.uniform(1.3, 2.0, points)
        clean = reproduce(INC, rd, 1.0, sigma[:, None], n=n[:, None], model=model, normal_tilt=tau[:, None])
        truth_rs = fresnel(n, 0.0)
    noisy = clean + rng.normal(0.0, noise, clean.shape)
    if clipped:
        peak = clean.max(axis=-1, keepdims=True)
        level = rng.uniform(0.3, 0.9, (points, bands, 1))
        ceiling = rd[..., None] + (1.0 - level) * (peak - rd[..., None])
    else:
        ceiling = np.full(clean.shape[:-1] + (1,), np.inf)
    saturated = noisy >= ceiling
    truth = {"Rd": rd, "Rs": truth_rs, "σ": sigma, "n": n, "τ": tau, **extra}
    return np.minimum(noisy, ceiling), saturated, truth


def interval(result, field):
    """(low, high, source) of a FitResult field's 95 % interval, or None where it has none."""
    estimate = getattr(result, field, None)
    if estimate is None:
        return None
    estimate = np.asarray(estimate, dtype=float)
    given = getattr(result, f"{field}_interval", None)
    if given is not None:
        given = np.asarray(given, dtype=float)
        return given[..., 0], given[..., 1], "interval"
    sd = getattr(result, f"{field}_sd", None)
    if sd is None:
        return None
    sd = np.asarray(sd, dtype=float)
    return estimate - Z95 * sd, estimate + Z95 * sd, "±1.96 SE"


def coverage(result, truth, names, joint, bands, ok_only, tilt_free):
    """Per parameter: (coverage, share without a finite interval, fits, source). An ``Rs`` drawn
    per band (coloured) is held against the fit's ``Rs`` per band."""
    status = np.asarray(result.status)
    out = {}
    for name in names:
        if name not in truth or (name == "n" and not np.isfinite(truth["n"]).any()):
            continue
        if name == "τ" and not (tilt_free and getattr(result, "normal_tilt_sd", None) is not None):
            continue
        per_band = name == "Rs" and np.ndim(truth["Rs"]) == 2
        field = "specular_reflectance_band" if per_band else PARAMETERS[name]
        found = interval(result, field)
        if found is None:
            continue
        low, high, source = found
        true = truth[name]
        if name == "Rd" or per_band:
            st = status[:, None] if joint else status
        else:
            true = true if joint else np.broadcast_to(true[:, None], (true.size, bands))
            st = status
        true = np.broadcast_to(true, low.shape)
        st = np.broadcast_to(st, low.shape)
        est = np.asarray(getattr(result, field), dtype=float)
        usable = np.isfinite(low) & np.isfinite(high) & np.isfinite(est)
        if ok_only:
            usable &= st == OK
        held = (low <= true) & (true <= high)
        share = float(held[usable].mean()) if usable.any() else np.nan
        out[name] = (share, float(1 - usable.mean()), int(usable.sum()), source)
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--models", default="torrance-sparrow,microfacet,ggx,two-lobe,coloured", help="Models to draw and fit."
    )
    parser.add_argument("--methods", default="nonlinear,censored", help="Full-curve methods (default %(default)s).")
    parser.add_argument("--modes", default="per_band,joint", help="per_band and/or joint (default %(default)s).")
    parser.add_argument("--points", type=int, default=1000, help="Points per model and clipping (default %(default)s).")
    parser.add_argument("--bands", type=int, default=3)
    parser.add_argument("--noise", type=float, default=0.01, help="Gaussian noise SD, reflection units.")
    parser.add_argument("--tilt", choices=("given", "free"), default="given", help="normal_tilt = truth, or None.")
    parser.add_argument("--fit-model", default="same", help="Model of the fits: same (as drawn) or a name.")
    parser.add_argument("--ok-only", action="store_true", help="Count only fits with status OK.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="60 points: checks the script in about 30 s.")
    args = parser.parse_args()
    if args.quick:
        args.points = 60
    header("dichroma interval coverage (issue 16)", args)
    start_time = time.perf_counter()
    modes = [m for m in parse_list(args.modes) if m in ("per_band", "joint")]
    names = list(PARAMETERS)
    rows, verdicts, sources = [], [], {}
    for m_index, model in enumerate(parse_list(args.models)):
        kind = model_kind(model)
        if kind not in ("free", "fresnel", *OWN_KINDS):
            print(f"skipped {model}: {kind}")
            continue
        for c_index, clipped in enumerate((False, True)):
            rng = np.random.default_rng([args.seed, m_index, c_index])
            values, saturated, truth = draw(model, kind, args.points, args.bands, args.noise, clipped, rng)
            noise_sd = np.full(values.shape[:-1], args.noise)
            fit_model = model if args.fit_model == "same" else args.fit_model
            for method in parse_list(args.methods):
                for mode in modes:
                    joint = mode == "joint"
                    try:
                        api.check_fit_options(method, fit_model, joint, None)
                    except dichroma.InputError as exc:
                        print(f"skipped {method}/{fit_model} {mode}: {exc}")
                        continue
                    if args.tilt == "given":
                        tilt = truth["τ"] if joint else np.broadcast_to(truth["τ"][:, None], noise_sd.shape)
                    else:
                        tilt = None
                    r = dichroma.fit(
                        values, INC, saturated=saturated, noise_sd=noise_sd, normal_tilt=tilt,
                        method=method, model=fit_model, joint=joint,
                    )  # fmt: skip
                    cov = coverage(r, truth, names, joint, args.bands, args.ok_only, args.tilt == "free")
                    status = np.asarray(r.status)
                    case = f"{model}, {'clipped' if clipped else 'unclipped'}, {method}/{fit_model}, {mode}"
                    cells = []
                    for name in names:
                        if name in cov:
                            share, missing, _, source = cov[name]
                            sources.setdefault(name, set()).add(source)
                            cells.append(f"{100 * share:.1f}" + (f" ({missing:.0%} n/a)" if missing >= 0.005 else ""))
                        else:
                            cells.append("")
                    rows.append(
                        [model, "clipped" if clipped else "none", f"{method}/{fit_model}", mode, status.size]
                        + [f"{np.mean(status == OK):.0%}", status_shares(status)]
                        + cells
                    )
                    verdicts.append((case, cov))
    if not rows:
        print("nothing to run")
        return
    print_table(
        f"Share of 95 % intervals holding the truth, %; {args.points} points × {args.bands} bands per set, "
        f"Gaussian noise SD {args.noise}, tilt {args.tilt}",
        ["drawn from", "clip", "method/model", "mode", "fits", "OK", "other statuses"] + names,
        rows,
        notes=[
            "fits: curves (per_band) or points (joint). Interval used: "
            + "; ".join(f"{name}: {', '.join(sorted(s))}" for name, s in sources.items())
            + f". Counted: fits with a finite estimate and interval{' and status OK' if args.ok_only else ''}; "
            "(x% n/a): share of fits without one."
        ],
    )
    print(f"## Bar: every coverage within {100 * BAR[0]:.0f}–{100 * BAR[1]:.0f} %")
    for case, cov in verdicts:
        shares = {k: v[0] for k, v in cov.items() if np.isfinite(v[0])}
        passed = all(BAR[0] <= s <= BAR[1] for s in shares.values()) if shares else None
        measured = ", ".join(f"{k} {100 * s:.1f}" for k, s in shares.items()) or "no interval"
        bar(case, measured, passed, f"{100 * BAR[0]:.0f}–{100 * BAR[1]:.0f} % each")
    print(f"\ntotal {time.perf_counter() - start_time:.0f} s")


if __name__ == "__main__":
    main()
