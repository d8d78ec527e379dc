"""Where the wall time of ``rvio2 diagnose`` goes: one run of the command's own code
(``cli.main.main``, in this process) with every job of its pool of workers timed from its submission
to its end (the first ones from the workers' warm-up's end) — the workers' warm-up, each fit (base, refits, the drift test's walks), the report's
figure parts — and this process's phases between them, plus the CPU time of this process and of the
workers. A fit is submitted only when a worker is free (effect_tests.run_fits), so its submission is
its start.

    python benchmarks/diagnose_timeline.py [--data DIR] [--duration 30] [--out docs/results/diagnose_timeline.md]

Without ``--data``: the 30 s of benchmarks/bench_diagnose.py (simulated ``handheld``, 150 features,
a hidden 10 ms time offset). Writes the Markdown table and a PNG chart next to it.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _label(fn, args) -> str:
    name = getattr(fn, "__name__", str(fn))
    if name == "_job":
        model = args[0][1]
        effects = ", ".join(model.effects) or "base"
        walks = getattr(model, "walks", {}) or {}
        return f"fit: {effects}" + (f" (walk {', '.join(f'{n} {q:.2g}' for n, q in walks.items())})" if walks else "")
    if name == "sleep":
        return "worker start (warm-up)"
    if name == "figure_part":
        return "figures: " + ", ".join(args[-1])
    return name


def timeline(argv: list[str]) -> tuple[list, dict]:
    """Run ``rvio2 ARGV`` here; returns ``(jobs, phases)``: jobs ``(start, end, label)`` and this
    process's phases ``{name: (start, end)}``, in seconds from the start."""
    from rvio2_gtsam.cli import diagnose_cmd
    from rvio2_gtsam.cli.main import main
    from rvio2_gtsam.diagnosis import drift, report

    t0 = time.perf_counter()
    jobs: list = []
    phases: dict = {}
    submit = ProcessPoolExecutor.submit

    def timed_submit(self, fn, *args, **kwargs):
        start = time.perf_counter() - t0
        label = _label(fn, args)
        fut = submit(self, fn, *args, **kwargs)
        fut.add_done_callback(lambda f: jobs.append((start, time.perf_counter() - t0, label)))
        return fut

    def phase(module, name, title):
        real = getattr(module, name)

        def wrapped(*a, **k):
            s = time.perf_counter() - t0
            try:
                return real(*a, **k)
            finally:
                phases.setdefault(title, (s, time.perf_counter() - t0))
        setattr(module, name, wrapped)
        return real

    patched = [(ProcessPoolExecutor, "submit", submit)]
    ProcessPoolExecutor.submit = timed_submit
    patched += [(diagnose_cmd, "load", phase(diagnose_cmd, "load", "read the data, measure the noise")),
                (report, "run_effect_tests", phase(report, "run_effect_tests", "effect tests (fits, then statistics)")),
                (drift, "drift_tests", phase(drift, "drift_tests", "drift test (its walks: speculated)")),
                (report, "write_diagnosis", phase(report, "write_diagnosis", "report (figures, JSON, HTML)"))]
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            rc = main(argv)
    finally:
        for obj, name, real in patched:
            setattr(obj, name, real)
    phases["total"] = (0.0, time.perf_counter() - t0)
    if rc != 0:
        raise SystemExit(f"rvio2 {' '.join(argv)}: exit code {rc}")
    return sorted(jobs), phases


def chart(jobs, phases, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10, 0.32 * (len(jobs) + len(phases)) + 1.4))
    rows = [(s, e, lab, "tab:gray") for lab, (s, e) in phases.items() if lab != "total"]
    colour = {"fit": "tab:blue", "worker": "tab:green", "figures": "tab:orange"}
    rows += [(s, e, lab, colour.get(lab.split()[0].rstrip(":"), "tab:purple")) for s, e, lab in jobs]
    for i, (s, e, lab, c) in enumerate(rows):
        ax.barh(i, e - s, left=s, color=c, height=0.7)
        ax.text(e + 0.2, i, f"{lab} ({e - s:.1f} s)", va="center", fontsize=7)
    ax.set_yticks([])
    ax.invert_yaxis()
    ax.set_xlim(0, phases["total"][1] * 1.7)
    ax.set_xlabel("wall time since the command started [s]")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=None, help="a data set (default: the simulated 30 s of bench_diagnose)")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "diagnose_timeline.md")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:  # in another process: this one starts the command as a user's would (nothing imported)
            import subprocess

            data = Path(tmp) / "data"
            subprocess.run([sys.executable, "-c", "import sys; from rvio2_gtsam.sim.simulate import SimConfig, simulate, "
                            "write_simulation; write_simulation(simulate(SimConfig(duration=float(sys.argv[1]), seed=0, "
                            "effects={'time_offset': [0.01]})), sys.argv[2])", str(args.duration), str(data)], check=True)
            what = f"simulated `handheld`, {args.duration:g} s, 150 features, hidden `time_offset` 10 ms"
        else:
            what = f"`{data}`"
        cpu0, kids0 = time.process_time(), resource.getrusage(resource.RUSAGE_CHILDREN)
        jobs, phases = timeline(["diagnose", str(data), "--out", str(Path(tmp) / "diag")])
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu_parent = time.process_time() - cpu0
        cpu_workers = (kids.ru_utime - kids0.ru_utime) + (kids.ru_stime - kids0.ru_stime)
    total = phases["total"][1]
    ready = sorted(e for _, e, lab in jobs if lab.startswith("worker start"))
    if ready:  # a job submitted before its worker was ready starts when the worker is (the first ones)
        early = sorted((j for j in jobs if not j[2].startswith("worker start") and j[0] < ready[-1]), key=lambda j: j[0])
        starts = {id(j): max(j[0], r) for j, r in zip(early, ready)}
        jobs = sorted((starts.get(id(j), j[0]), j[1], j[2]) for j in jobs)
    fits = [j for j in jobs if j[2].startswith("fit")]
    figs = [j for j in jobs if j[2].startswith("figures")]
    busy = sum(e - s for s, e, _ in fits)
    first, last = min(s for s, _, _ in fits), max(e for _, e, _ in fits)
    cores = os.cpu_count() or 1
    png = args.out.with_suffix(".png")
    chart(jobs, phases, png, f"rvio2 diagnose: {len(fits)} fits on {cores} cores, {total:.1f} s")
    lines = [
        "# Where the wall time of `rvio2 diagnose` goes",
        "",
        f"`python benchmarks/diagnose_timeline.py{'' if args.data is None else ' --data ' + str(args.data)}` on "
        f"{platform.machine()} ({cores} cores), Python {platform.python_version()}; {what}. One run; every "
        "job of the pool timed from its start (its submission: a fit is submitted when a worker is free; the "
        "first ones, submitted while the workers warm up, from the warm-up's end) to its end.",
        "",
        f"- wall time **{total:.1f} s**; CPU time: this process {cpu_parent:.1f} s, the workers {cpu_workers:.1f} s "
        f"(together {(cpu_parent + cpu_workers) / total:.2f} of {cores} cores over the run)",
        f"- {len(fits)} fits: {busy:.1f} s in all ({busy / cores:.1f} s over {cores} workers), from {first:.1f} s to "
        f"{last:.1f} s ({last - first:.1f} s): the workers were fitting {busy / (cores * (last - first)):.0%} of that time",
        f"- before the first fit: {first:.1f} s; after the last: {total - last:.1f} s "
        f"(of which the figures {sum(e - s for s, e, _ in figs) / max(len(figs), 1):.1f} s a part, {len(figs)} parts)",
        "",
        f"![timeline]({png.name})",
        "",
        "| start s | end s | s | job or phase |",
        "|---:|---:|---:|---|",
    ]
    rows = sorted([(s, e, f"*{lab}* (this process)") for lab, (s, e) in phases.items() if lab != "total"] + jobs)
    lines += [f"| {s:.1f} | {e:.1f} | {e - s:.1f} | {lab} |" for s, e, lab in rows]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines[4:8]))
    print(f"wrote {args.out} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
