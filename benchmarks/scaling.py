"""Scaling: ms per step against N on the dense slope, next to the two reference implementations.

``lawine bench scaling`` runs the dense-slope scene (:mod:`benchmarks.dense_slope`,
written with the collision systems) at N = 1k, 10k, 100k and 1M particles
(``--max-n`` caps it) and reports, per N:

* ms per step, in total and per system (the schedule's own per-system timers),
  and steps per second;
* the first step apart (numba compilation or cache loading, ``compile_s``);
* **peak memory**: the peak resident set size of the process that ran that N
  (``VmHWM`` in /proc/self/status on Linux; ``ru_maxrss`` elsewhere). Each N
  runs in a *fresh* Python process, so the figure is that size's own peak (it
  includes the interpreter, numpy and numba, ~100-150 MB, see the 1k row);
* the exponent b of a least-squares fit ``time ~ N^b`` over the sizes >= 10k
  (below that the per-step overhead of the schedule dominates); a run with
  fewer than two such sizes (``--max-n 10000``, ``--quick``) fits nothing and
  says so, and the headings name the sizes actually run;
* ms per step and per system again at N >= 10k with ``--parallel-threads``
  threads (default 2; 0 or 1 skips), and the issue's speed targets
  (:data:`TARGETS`) against both, met or not.

The same run times the two references at the sizes where they finish: the
pure-Python per-particle loop (:mod:`benchmarks.reference_python`) and the
esper entity-per-particle ECS (:mod:`benchmarks.reference_esper`), started
from the same particles and terrain. A reference size is skipped when the
previous size predicts more than ``--ref-budget`` seconds per step (linear
extrapolation). The speed-up ratios (reference ms / lawine ms at equal N) are
printed side by side and drawn in ``scaling.png``.

Timing follows :mod:`benchmarks.timing`: warm-up excluded, median of
``--repeats`` samples (at least 5, the default) for lawine and for both
references; each lawine sample is as many steps as fill ~20 ms (at most 50), a
reference sample ~50 ms, so sub-millisecond steps are not lost in timer noise.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.timing import show

__all__ = ["SIZES", "dense_slope_available", "exponent_text", "fit_exponent", "fit_sizes", "run", "short",
           "time_lawine", "time_reference"]

SIZES = (1_000, 10_000, 100_000, 1_000_000)
REFERENCES = ("python", "esper")
#: the physics issue's targets, median ms per step on the dense slope: (N, parallel?, ms)
TARGETS = ((100_000, False, 20.0), (100_000, True, 12.0), (1_000_000, False, 150.0), (1_000_000, True, 150.0))
#: a lawine sample lasts at least this long (s), in whole steps
SAMPLE_S = 0.02
#: the exponent is fitted over N >= this (below it the schedule's per-step overhead dominates)
FIT_MIN_N = 10_000
#: a reference takes no more samples once they took this long (s), but never fewer than 5
REF_SAMPLES_S = 30.0


# -- the scene ------------------------------------------------------------------------------------
def _dense_slope():
    try:
        import benchmarks.dense_slope as module
    except ModuleNotFoundError as err:
        if err.name == "benchmarks.dense_slope":
            return None
        raise
    return module


def dense_slope_available() -> bool:
    return _dense_slope() is not None


def build_scene(n: int, threads: int = 1):
    """The dense-slope scene at ``n`` particles, from benchmarks/dense_slope.py."""
    module = _dense_slope()
    if module is None:
        raise RuntimeError("benchmarks/dense_slope.py does not exist yet")
    from engine.scene import Scene

    for name in ("build_dense_slope", "dense_slope_scene", "build_scene", "make_scene", "scene"):
        fn = getattr(module, name, None)
        if callable(fn):
            made = _call(fn, n=n, threads=threads)
            return Scene.from_toml(made, path="<dense-slope>") if isinstance(made, str) else made
    for name in ("dense_slope_toml", "scene_toml", "toml"):
        fn = getattr(module, name, None)
        if callable(fn):
            return Scene.from_toml(_call(fn, n=n, threads=threads), path="<dense-slope>")
    raise RuntimeError("benchmarks/dense_slope.py has no scene builder this benchmark knows")


def _settle(scene) -> None:
    """Let the dense slope's packing land before anything is timed (its module's ``settle``)."""
    module = _dense_slope()
    settle = getattr(module, "settle", None) if module is not None else None
    if callable(settle):
        settle(scene)


def _call(fn, **kwargs):
    import inspect

    params = inspect.signature(fn).parameters
    accepted = {}
    for key, value in kwargs.items():
        for alias in {"n": ("n", "particles", "count", "N"), "threads": ("threads",)}[key]:
            if alias in params:
                accepted[alias] = value
                break
    if not any(k in accepted for k in ("n", "particles", "count", "N")):
        first = next(iter(params), None)
        return fn(kwargs["n"]) if first else fn()
    return fn(**accepted)


def reference_scene(scene) -> Any:
    """The dense slope's state (landed: the one lawine is timed from) as a
    :class:`~benchmarks.reference_python.RefScene`."""
    from benchmarks.reference_python import Heightmap, RefScene
    from components.terrain import Terrain

    snap = scene.snapshot()
    blocks = scene.blocks()
    e = float(np.mean(np.concatenate([b.live("restitution") for b in blocks]))) if blocks else 0.5
    mu = float(np.mean(np.concatenate([b.live("friction") for b in blocks]))) if blocks else 0.3
    terrains = [t for _, (t,) in scene.components(Terrain)]
    hm = None
    if terrains:
        t = terrains[0]
        hm = Heightmap(t.heights, t.x0, t.z0, t.cell)
        e *= t.restitution
        mu *= t.friction
    drag = 0.0
    quadratic = None
    m, r = snap["mass"], snap["radius"]
    for entry in scene.systems():
        if entry.name == "drag":
            sysd = entry.system
            linear = float(getattr(sysd, "linear", 0.0) or 0.0)
            drag = float(np.mean(linear / m)) if m.size else 0.0
            # c2 = quadratic + 1/2 rho Cd pi r^2 (kg/m), per particle, divided by the mass
            c2 = float(getattr(sysd, "quadratic", 0.0) or 0.0) + 0.5 * float(
                getattr(sysd, "air_density", 0.0) or 0.0) * float(getattr(sysd, "cd", 0.0) or 0.0) * np.pi * r**2
            quadratic = c2 / m
    return RefScene(
        position=snap["position"], velocity=snap["velocity"], radius=snap["radius"], mass=snap["mass"],
        dt=scene.dt / scene.substeps, gravity=tuple(float(g) for g in scene.gravity), drag_rate=drag,
        quadratic=quadratic,
        restitution=e, friction=mu, heightmap=hm,
    )


# -- workers (each size in its own process) -------------------------------------------------------
def _peak_rss_mb() -> float:
    """This process's peak resident set size, MB.

    Linux: ``VmHWM`` from /proc/self/status, the high-water mark of this
    process's own address space. (``ru_maxrss`` survives ``fork`` + ``exec``, so
    in a worker it would start at the parent's size.) Elsewhere ``ru_maxrss``.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # Linux: kB, macOS: bytes
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20


def time_lawine(n: int, threads: int = 1, repeats: int = 5) -> dict[str, Any]:
    """ms per step (median of >= 5 samples), per system, first-step cost, peak RSS, for one N."""
    t0 = time.perf_counter()
    scene = build_scene(n, threads)
    build_s = time.perf_counter() - t0
    try:
        entries = [e for e in scene.systems() if e.stage in ("spawn", "forces", "integrate", "collide", "post")]
        t0 = time.perf_counter()
        scene.step(1)  # warm-up: compiles or loads the numba kernels
        first_s = time.perf_counter() - t0
        _settle(scene)  # (untimed: the packing lands first)
        t0 = time.perf_counter()
        scene.step(1)
        one = max(time.perf_counter() - t0, 1e-6)
        k = max(1, min(50, int(SAMPLE_S / one)))
        samples, per_system = [], {e.name: [] for e in entries}
        for _ in range(max(5, repeats)):
            before = {e.name: e.total_ms for e in entries}
            t0 = time.perf_counter()
            scene.step(k)
            samples.append((time.perf_counter() - t0) / k)
            for e in entries:
                per_system[e.name].append((e.total_ms - before[e.name]) / k)
        med = statistics.median(samples)
        count = scene.particle_count
    finally:
        scene.close()
    return {
        "impl": "lawine", "n": n, "particles_at_end": count, "threads": threads,
        "ms_per_step": med * 1e3, "min_ms_per_step": min(samples) * 1e3, "steps_per_s": 1.0 / med,
        "steps_per_sample": k, "samples": len(samples), "first_step_s": first_s,
        "compile_s": max(0.0, first_s - med), "build_s": build_s,
        "per_system_ms": {name: statistics.median(v) for name, v in per_system.items()},
        "peak_rss_mb": _peak_rss_mb(),
    }


def time_reference(impl: str, n: int, repeats: int = 5, budget_s: float | None = None) -> dict[str, Any]:
    """ms per step of a reference implementation on the dense slope at N, from the landed packing
    lawine is timed from."""
    from benchmarks.timing import measure

    scene = build_scene(n, 1)
    substeps = scene.substeps
    try:
        _settle(scene)  # the state lawine is timed from, landed (the references do the same work on it)
        ref_scene = reference_scene(scene)
    finally:
        scene.close()
    del scene
    if impl == "python":
        from benchmarks.reference_python import PythonReference

        ref = PythonReference(ref_scene)
    else:
        from benchmarks.reference_esper import EsperReference

        ref = EsperReference(ref_scene)
    # one lawine step is `substeps` substeps; the reference steps by the substep
    t0 = time.perf_counter()
    ref.run(substeps)  # warm-up step, timed apart
    first = time.perf_counter() - t0
    k = max(1, min(50, int(0.05 / max(first, 1e-6))))  # steps per sample: ~50 ms, so timer noise is small
    budget_s = REF_SAMPLES_S if budget_s is None else budget_s
    timing = measure(lambda: ref.run(substeps * k), repeats=repeats, budget_s=budget_s, warmup=False)
    if hasattr(ref, "close"):
        ref.close()
    per_step = timing.median_s / k
    return {
        "impl": impl, "n": n, "ms_per_step": per_step * 1e3, "min_ms_per_step": timing.min_s / k * 1e3,
        "steps_per_s": 1.0 / per_step, "samples": timing.repeats, "steps_per_sample": k, "first_step_s": first,
        "peak_rss_mb": _peak_rss_mb(), "substep_dt": ref_scene.dt, "substeps": substeps,
    }


def _worker(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.scaling")
    p.add_argument("--impl", choices=("lawine", *REFERENCES), required=True)
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    if a.impl == "lawine":
        out = time_lawine(a.n, a.threads, a.repeats)
    else:
        out = time_reference(a.impl, a.n, a.repeats)
    print("RESULT " + json.dumps(out))
    return 0


def _spawn(impl: str, n: int, threads: int, repeats: int, timeout: float) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "benchmarks.scaling", "--impl", impl, "--n", str(n),
           "--threads", str(threads), "--repeats", str(repeats)]
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ)
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=root, env=env)
    except subprocess.TimeoutExpired:
        return {"impl": impl, "n": n, "error": f"took more than {timeout:.0f} s"}
    for line in done.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
    return {"impl": impl, "n": n, "error": f"exit {done.returncode}: {tail}"}


# -- analysis -------------------------------------------------------------------------------------
def fit_sizes(ns: list[int], ms: list[float], min_n: int = FIT_MIN_N) -> list[int]:
    """The sizes :func:`fit_exponent` fits: those >= ``min_n`` with a positive time."""
    return sorted(n for n, t in zip(ns, ms) if n >= min_n and t > 0)


def fit_exponent(ns: list[int], ms: list[float], min_n: int = FIT_MIN_N) -> float:
    """b in ms ~ N^b, least squares in log-log over the sizes >= ``min_n``; nan when fewer than two
    (smaller sizes are never fitted in: there the schedule's fixed cost per step hides the scaling)."""
    pts = [(n, t) for n, t in zip(ns, ms) if n >= min_n and t > 0]
    if len(pts) < 2:
        return math.nan
    x, y = np.log(np.array(pts, dtype=float)).T
    return float(np.polyfit(x, y, 1)[0])


def short(n: int) -> str:
    """1000 -> "1k", 1000000 -> "1M"; other counts as digits with commas."""
    for unit, name in ((1_000_000, "M"), (1_000, "k")):
        if n >= unit and n % unit == 0:
            return f"{n // unit:,}{name}"
    return f"{n:,}"


def _sizes_text(ns: list[int]) -> str:
    return ", ".join(short(n) for n in ns) or "none"


def exponent_text(data: dict[str, Any]) -> str:
    """The fit, said for the sizes it was made from: "time ~ N^1.10 over N = 10k, 100k, 1M", or why none."""
    b, used = data.get("exponent"), list(data.get("exponent_sizes") or [])
    if isinstance(b, int | float) and math.isfinite(b):
        return f"time ~ N^{b:.2f} (lawine; least squares in log-log over N = {_sizes_text(used)})"
    ran = sorted({r["n"] for r in data.get("rows", []) if r.get("impl") == "lawine" and "ms_per_step" in r})
    return (f"no exponent fitted: that needs two sizes of at least {short(FIT_MIN_N)}, and lawine was measured at "
            f"N = {_sizes_text(ran)}")


def run(args: Any, out: Path) -> int:
    """``lawine bench scaling``.

    scaling.json is rewritten after every size, with ``complete: false`` until the figure is written;
    ``planned`` and ``done`` list the (implementation, N) runs."""
    from benchmarks.report import provenance, write_csv, write_json
    from benchmarks.timing import MIN_REPEATS, say

    if not dense_slope_available():
        show("lawine bench scaling: not available yet (benchmarks/dense_slope.py, the dense-slope scene, "
              "does not exist yet)")
        return 0
    max_n = int(getattr(args, "max_n", SIZES[-1]))
    threads = int(getattr(args, "threads", 1))
    budget = float(getattr(args, "ref_budget", 3.0))
    quick = bool(getattr(args, "quick", False))
    repeats = getattr(args, "repeats", None) or MIN_REPEATS
    parallel = int(getattr(args, "parallel_threads", 2))
    sizes = [n for n in SIZES if n <= max_n] or [SIZES[0]]
    if quick:
        sizes = [n for n in sizes if n <= 10_000]
    parallel_sizes = [n for n in sizes if n >= 10_000] if parallel > 1 else []
    data = provenance("scaling", {"quick": quick, "repeats": repeats, "max_n": max_n, "threads": threads,
                                  "parallel_threads": parallel, "ref_budget": budget})
    data.update({
        "sizes": sizes, "threads": threads, "parallel_threads": parallel,
        "memory_method": "peak RSS of a fresh process per size (VmHWM from /proc/self/status)",
        "rows": [], "skipped": [],
        "planned": [f"lawine {n:,}" for n in sizes] + [f"lawine-parallel {n:,}" for n in parallel_sizes]
        + [f"{impl} {n:,}" for impl in REFERENCES for n in sizes],
    })

    def save() -> None:
        rows = data["rows"]
        lawine = [r for r in rows if r["impl"] == "lawine" and "ms_per_step" in r]
        ns, ms = [r["n"] for r in lawine], [r["ms_per_step"] for r in lawine]
        b = fit_exponent(ns, ms)
        data["exponent"] = b if math.isfinite(b) else None
        data["exponent_sizes"] = fit_sizes(ns, ms) if math.isfinite(b) else []
        data["ratios"] = ratios(rows)
        write_json(out / "scaling.json", data)
        flat = []
        for r in rows:
            row = {k: v for k, v in r.items() if k != "per_system_ms"}
            for name, ms_ in (r.get("per_system_ms") or {}).items():
                row[f"ms_{name}"] = ms_
            flat.append(row)
        write_csv(out / "scaling.csv", flat)

    def record(r: dict[str, Any], label: str) -> None:
        data["rows"].append(r)
        data["done"].append(label)
        save()
        _print_row(r)

    for n in sizes:
        say(f"  scaling lawine N = {n:,} ...", end="\r")
        record(_spawn("lawine", n, threads, repeats, timeout=600), f"lawine {n:,}")
    for n in parallel_sizes:
        say(f"  scaling lawine N = {n:,}, {parallel} threads ...", end="\r")
        r = _spawn("lawine", n, parallel, repeats, timeout=600)
        r["impl"] = "lawine-parallel"
        record(r, f"lawine-parallel {n:,}")
    for impl in REFERENCES:
        last: dict[str, Any] | None = None
        for n in sizes:
            if last is not None and "ms_per_step" in last:
                predicted = last["ms_per_step"] * 1e-3 * n / last["n"]
                if predicted > budget:
                    data["skipped"].append({"impl": impl, "n": n, "predicted_s_per_step": predicted})
                    data["done"].append(f"{impl} {n:,}")
                    show(f"{impl:>7} N={n:>9,}: skipped (predicted {predicted:.1f} s per step > {budget:g} s)")
                    continue
            say(f"  scaling {impl} N = {n:,} ...", end="\r")
            last = _spawn(impl, n, 1, repeats, timeout=max(60.0, 20 * budget))
            record(last, f"{impl} {n:,}")
    save()
    print_ratios(data)
    figure = plot(data, out / "scaling.png")
    data["figures"] = [figure.name] if figure is not None else []
    data["complete"] = True
    save()
    show(f"wrote {', '.join(str(out / f) for f in ('scaling.json', 'scaling.csv', *data['figures']))}")
    return 0


def ratios(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    lawine = {r["n"]: r for r in rows if r["impl"] == "lawine" and "ms_per_step" in r}
    out = []
    for n, lr in sorted(lawine.items()):
        row: dict[str, Any] = {"n": n, "lawine_ms": lr["ms_per_step"]}
        for impl in REFERENCES:
            ref = next((r for r in rows if r["impl"] == impl and r["n"] == n and "ms_per_step" in r), None)
            row[f"{impl}_ms"] = ref["ms_per_step"] if ref else None
            row[f"{impl}_speedup"] = ref["ms_per_step"] / lr["ms_per_step"] if ref else None
        out.append(row)
    return out


def _print_row(r: dict[str, Any]) -> None:
    if "error" in r:
        show(f"{r['impl']:>7} N={r['n']:>9,}: FAILED ({r['error']})")
        return
    extra = ""
    if r["impl"] in ("lawine", "lawine-parallel"):
        top = sorted(r["per_system_ms"].items(), key=lambda kv: -kv[1])[:4]
        extra = "  [" + ", ".join(f"{k} {v:.2f}" for k, v in top) + "]"
        extra += f"  first step {r['first_step_s']:.2f} s"
    show(f"{r['impl']:>7} N={r['n']:>9,}: {r['ms_per_step']:10.2f} ms/step {r['steps_per_s']:9.1f} steps/s "
          f"peak RSS {r['peak_rss_mb']:7.0f} MB{extra}")


def print_ratios(data: dict[str, Any]) -> None:
    show(exponent_text(data))
    show(f"{'N':>9}  {'lawine ms':>10}  {'python ms':>10}  {'speed-up':>8}  {'esper ms':>10}  {'speed-up':>8}")

    def cell(v: float | None, f: str, suffix: str = "") -> str:
        return format(v, f) + suffix if v is not None else "-"

    for r in data["ratios"]:
        show(f"{r['n']:>9,}  {r['lawine_ms']:>10.2f}  {cell(r['python_ms'], '.1f'):>10}  "
             f"{cell(r['python_speedup'], '.1f', 'x'):>8}  {cell(r['esper_ms'], '.1f'):>10}  "
             f"{cell(r['esper_speedup'], '.1f', 'x'):>8}")


def plot(data: dict[str, Any], path: Path) -> Path | None:
    from benchmarks.report import new_figure, save_figure

    made = new_figure(2, 1, size=(10.0, 4.0))
    if made is None:
        show("lawine bench: matplotlib not installed (pip install lawine[bench]); no figure")
        return None
    fig, axes = made
    ax, ax_sys = axes[0]
    for impl, style in (("lawine", "o-"), ("python", "s--"), ("esper", "^--")):
        rs = sorted((r for r in data["rows"] if r["impl"] == impl and "ms_per_step" in r), key=lambda r: r["n"])
        if rs:
            ax.loglog([r["n"] for r in rs], [r["ms_per_step"] for r in rs], style, label=impl)
    for r in data.get("ratios") or []:  # the speed-ups, written next to the reference points
        for impl, dy in (("python", 1.15), ("esper", 0.8)):
            if r.get(f"{impl}_speedup"):
                ax.annotate(f"{r[f'{impl}_speedup']:.1f}x", (r["n"], r[f"{impl}_ms"] * dy), fontsize=7,
                            ha="center", color="C1" if impl == "python" else "C2")
    lawine = sorted((r for r in data["rows"] if r["impl"] == "lawine" and "ms_per_step" in r), key=lambda r: r["n"])
    if lawine:
        ns = np.array([r["n"] for r in lawine], dtype=float)
        ax.loglog(ns, lawine[-1]["ms_per_step"] * ns / ns[-1], "k:", lw=0.8, label="slope 1 (O(N))")
        names = list(lawine[-1]["per_system_ms"])
        bottom = np.zeros(len(lawine))
        for name in names:
            vals = np.array([r["per_system_ms"].get(name, 0.0) for r in lawine])
            ax_sys.bar(range(len(lawine)), vals / np.maximum(1e-12, [r["ms_per_step"] for r in lawine]),
                       bottom=bottom, label=name)
            bottom += vals / np.maximum(1e-12, [r["ms_per_step"] for r in lawine])
        ax_sys.set_xticks(range(len(lawine)), [f"{r['n']:,}" for r in lawine])
        ax_sys.set_ylabel("share of the step")
        ax_sys.set_xlabel("N")
        ax_sys.set_title("where the step goes (lawine)", fontsize=9)
        ax_sys.legend(fontsize=6)
    ax.set_xlabel("particles N")
    ax.set_ylabel("ms per step")
    b = data.get("exponent")
    fit = (f"time ~ N^{b:.2f} over N = {_sizes_text(data.get('exponent_sizes') or [])}" if b is not None
           else f"no exponent fit (needs two N >= {short(FIT_MIN_N)})")
    ax.set_title(f"dense slope: {fit}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return save_figure(fig, path, data.get("command", "lawine bench scaling"), dpi=80)


def targets(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The :data:`TARGETS` that this run measured, each with its measured ms and whether it is met."""
    out = []
    for n, parallel, target in TARGETS:
        impl = "lawine-parallel" if parallel else "lawine"
        row = next((r for r in data["rows"] if r["impl"] == impl and r["n"] == n and "ms_per_step" in r
                    and (parallel or r.get("threads", 1) == 1)), None)  # a serial target needs a serial run
        if row is not None:
            out.append({"n": n, "threads": row["threads"], "target_ms": target, "measured_ms": row["ms_per_step"],
                        "met": row["ms_per_step"] <= target})
    return out


def markdown(data: dict[str, Any], links: dict[str, str]) -> str:
    from benchmarks.report import fmt, md_table

    measured = sorted({r["n"] for r in data["rows"] if r.get("impl") == "lawine"})
    span = (f"from {short(measured[0])} to {short(measured[-1])} particles" if len(measured) > 1
            else f"at {short(measured[0])} particles" if measured else "(no sizes measured)")
    lines = [f"### Scaling: the dense slope {span}", ""]
    repeats = (data.get("options") or {}).get("repeats", 5)
    lines.append(f"Produced by `{data['command']}`; {data.get('threads', 1)} thread(s); medians of {repeats} "
                 f"samples per size (a reference stops sooner once its samples took "
                 f"{REF_SAMPLES_S:g} s, never below 5). Peak memory: {data.get('memory_method')}.")
    lines.append("")
    if "scaling.png" in links:
        lines += [f"![scaling]({links['scaling.png']})", ""]
    lawine = sorted((r for r in data["rows"] if r["impl"] == "lawine" and "ms_per_step" in r), key=lambda r: r["n"])
    if lawine:
        systems = list(lawine[-1]["per_system_ms"])
        head = ["N", "ms/step (median)", "min", "steps/s", "first step, s", "peak RSS, MB",
                *[f"{s} ms" for s in systems]]
        rows = [[f"{r['n']:,}", fmt(r["ms_per_step"]), fmt(r.get("min_ms_per_step")), fmt(r["steps_per_s"]),
                 fmt(r["first_step_s"]),
                 fmt(r["peak_rss_mb"]), *[fmt(r["per_system_ms"].get(s)) for s in systems]] for r in lawine]
        lines += [md_table(head, rows), ""]
        fit = exponent_text(data)
        lines += [f"Fitted exponent: {fit}." if fit.startswith("time") else f"{fit[0].upper()}{fit[1:]}.", ""]
    rat = data.get("ratios") or []
    if rat:
        lines.append("Against the reference implementations (same particles and terrain, ms per step):")
        lines.append("")
        skipped = {(s["impl"], s["n"]): s["predicted_s_per_step"] for s in data.get("skipped", [])}

        def ref_cells(r: dict[str, Any], impl: str) -> list[str]:
            if r[f"{impl}_ms"] is None:
                why = skipped.get((impl, r["n"]))
                return [f"skipped (predicted {why:.1f} s/step)" if why else "-", "-"]
            return [fmt(r[f"{impl}_ms"]), f"{r[f'{impl}_speedup']:.1f}x"]

        lines.append(md_table(
            ["N", "lawine", "pure Python (objects + voxel dict)", "speed-up", "esper, entity per particle",
             "speed-up"],
            [[f"{r['n']:,}", fmt(r["lawine_ms"]), *ref_cells(r, "python"), *ref_cells(r, "esper")] for r in rat]))
    par = sorted((r for r in data["rows"] if r["impl"] == "lawine-parallel" and "ms_per_step" in r),
                 key=lambda r: r["n"])
    if par:
        systems = list(par[-1]["per_system_ms"])
        lines += ["", f"With {data.get('parallel_threads', 2)} threads (`threads = {data.get('parallel_threads', 2)}`, "
                      "the opt-in parallel kernels):", ""]
        lines.append(md_table(["N", "ms/step (median)", "min", *[f"{s} ms" for s in systems]],
                              [[f"{r['n']:,}", fmt(r["ms_per_step"]), fmt(r.get("min_ms_per_step")),
                                *[fmt(r["per_system_ms"].get(s)) for s in systems]] for r in par]))
    target_rows = targets(data)
    if target_rows:
        lines += ["", "The physics issue's speed targets (median full step):", ""]
        lines.append(md_table(["N", "threads", "target ms", "measured ms", ""],
                              [[f"{t['n']:,}", str(t["threads"]), fmt(t["target_ms"]), fmt(t["measured_ms"]),
                                "met" if t["met"] else "**not met**"] for t in target_rows]))
    failed = [r for r in data["rows"] if "error" in r]
    for r in failed:
        lines.append(f"\n{r['impl']} at N = {r['n']:,} failed: {r['error']}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(_worker(sys.argv[1:]))
