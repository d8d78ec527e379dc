"""Where the square-root filter's time goes: cProfile of one run.

    python benchmarks/profile_filter.py [--duration 10] [--features 200] [--out docs/results/filter_profile.md]

Simulated `handheld`, start from the truth, default settings (adaptive relinearization), after a warm-up run
(a process's one-time costs: imports, numba's kernel cache). The table lists
the functions with the largest cumulative time (their callees included) and the largest own time.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import pstats
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--features", type=int, default=200)
    p.add_argument("--top", type=int, default=18)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs/results/filter_profile.md")
    args = p.parse_args(argv)
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import run_estimator
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    warm = simulate(SimConfig(duration=1.0, seed=1, features=20)).dataset
    run_estimator("filter", warm, model_for(warm), init="groundtruth")  # the process's one-time costs (imports, caches)
    ds = simulate(SimConfig(duration=args.duration, seed=0, features=args.features)).dataset
    plain = run_estimator("filter", ds, model_for(ds), init="groundtruth").ms_per_step  # without the profiler
    prof = cProfile.Profile()
    prof.enable()
    res = run_estimator("filter", ds, model_for(ds), init="groundtruth")
    prof.disable()
    st = pstats.Stats(prof)
    total = sum(v[3] for v in st.stats.values() if v[3] > 0) and st.total_tt
    steps = len(res.t_ns)

    def rows(key):
        items = sorted(st.stats.items(), key=lambda kv: kv[1][3 if key == "cum" else 2], reverse=True)[: args.top]
        out = []
        for (file, line, fn), (cc, nc, tt, ct, _) in items:
            where = f"{Path(file).parent.name}/{Path(file).name}:{line}" if line else file
            out.append(f"| `{fn}` | `{where}` | {nc} | {1e3 * tt / steps:.2f} | {1e3 * ct / steps:.2f} | {100 * ct / total:.0f} % |")
        return out

    head = "| function | where | calls | own ms/step | cumulative ms/step | of the run |\n|---|---|---:|---:|---:|---:|"
    text = "\n".join([
        "# Square-root filter: profile of one run", "",
        f"`python benchmarks/profile_filter.py --duration {args.duration:g} --features {args.features}`: simulated "
        f"`handheld`, {steps} steps: {plain:.1f} ms/step without the profiler, {res.ms_per_step:.1f} ms/step under it "
        f"(the table's times include cProfile's overhead, which weighs most on the many small calls).", "",
        "## Largest cumulative time", "", head, *rows("cum"), "",
        "## Largest own time", "", head, *rows("own"), ""])
    args.out.write_text(text)
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("cumulative").print_stats(12)
    print(s.getvalue()[:3000])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
