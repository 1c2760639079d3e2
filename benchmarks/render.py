"""Render benchmark: where a frame's time goes, for 10k and 100k flakes at 1280x720.

Not a test (no pass/fail on speed): it prints and returns the median milliseconds
of each part of a frame, with ``glFinish()`` before and after every pass so the
GPU's (here: llvmpipe's, the CPU's) work is counted in the pass that caused it:

``simulation``   the fixed steps of the frame (gravity, integrate, terrain collision)
``interpolate``  prev + alpha (pos - prev) for every flake (numba)
``upload``       one glBufferSubData of the (n, 4) float32 instance rows, by pointer
``shadow``       the shadow-map pass (terrain and every flake into a 2048^2 depth map)
``main``         sky, lit terrain, flakes as instanced impostors
``overlays``     debug overlays on: bounds, grid, velocity vectors
``hud``          the text panel

Also measured alone: uploading 100k positions (1.6 MB) by pointer, the number
the brief bounds at 1 ms per frame.

Each flake count is timed over 20 frames (``--repeats``; 8 with ``--quick``)
after 3 warm-up frames, and every figure is the median over those frames.

::

    python -m benchmarks.render                 # 10k and 100k flakes, 1280x720
    python -m benchmarks.render --quick         # 1k and 10k, fewer frames
    python -m benchmarks.render --samples 4     # with 4x multisampling (the window default)
    python -m benchmarks.render --out DIR       # also write DIR/render.json
    lawine bench render                         # the same, results in bench-out/render.json

``render.json`` records, like every part of ``lawine bench``
(:func:`benchmarks.report.provenance`), the command as typed, the options it
ran with (``quick``, frames, flake counts, size, samples) and ``complete``;
``lawine bench readme`` refuses it when it was a ``--quick`` run, whichever
command made it.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["run_render_bench"]

SCENE = """
[scene]
name = "render-bench"
dt = {dt}
seed = 7
[systems.gravity]
[systems.integrate]
[systems.terrain]
outside = "ignore"
[view]
yaw = 30.0
pitch = 28.0
samples = {samples}
[[entities]]
name = "slope"
[entities.terrain]
function = "slope"
size = [120.0, 120.0]
cell = 1.0
angle = 28.0
bumpiness = 1.5
wavelength = 12.0
[[entities]]
name = "flakes"
[entities.particles]
position = [[0.0, 40.0, 0.0]]
radius = 0.12
capacity = {capacity}
"""

PASSES = ("simulation", "interpolate", "upload", "shadow", "main", "overlays", "hud")
#: frames per flake count (``repeats``), and those of ``--quick``; frames run before the timed ones
FRAMES, QUICK_FRAMES, WARMUP_FRAMES = 20, 8, 3


def _spawn(player: Any, n: int, seed: int = 1) -> None:
    """Fill the flake block to ``n`` particles in a layer over the slope (vectorised)."""
    block = player.scene.blocks()[0]
    block.kill(np.ones(block.count, bool))
    rng = np.random.default_rng(seed)
    xz = rng.uniform(-50.0, 50.0, (n, 2))
    heights = np.array([player.scene.resources["terrain"].height_at(xz[:, 0], xz[:, 1])]).ravel()
    y = heights + rng.uniform(0.3, 6.0, n)
    pos = np.column_stack([xz[:, 0], y, xz[:, 1]])
    block.spawn(position=pos, radius=np.full(n, 0.12), velocity=np.zeros((n, 3)))


def upload_ms(n: int = 100_000, repeats: int = 50) -> float:
    """Median ms of one glBufferSubData of n float32 (x, y, z, r) rows by pointer, glFinish-bounded."""
    from pyglet import gl

    from engine.gl.buffers import Buffer

    rows = np.random.default_rng(0).random((n, 4), dtype=np.float32)
    buf = Buffer()
    buf.upload(rows)
    times = []
    for _ in range(repeats):
        gl.glFinish()
        t0 = time.perf_counter()
        buf.upload(rows)
        gl.glFinish()
        times.append((time.perf_counter() - t0) * 1e3)
    buf.delete()
    return statistics.median(times)


def run_render_bench(
    out_dir: Path | None = None,
    quick: bool = False,
    repeats: int | None = None,
    counts: tuple[int, ...] | None = None,
    width: int = 1280,
    height: int = 720,
    samples: int = 0,
) -> dict[str, Any]:
    """Frame-time split per flake count; returns (and, with ``out_dir``, writes) the results as a dict.

    ``repeats``: timed frames per flake count (default 20, 8 with ``quick``; at least 5)."""
    import pyglet

    from benchmarks.report import provenance, write_json
    from benchmarks.timing import MIN_REPEATS

    pyglet.options["headless"] = True
    from engine.player import Player

    counts = tuple(counts or ((1_000, 10_000) if quick else (10_000, 100_000)))
    frames = max(MIN_REPEATS, repeats or (QUICK_FRAMES if quick else FRAMES))
    warmup = WARMUP_FRAMES
    meta = provenance("render", {"quick": quick, "frames": frames, "counts": list(counts), "width": width,
                                 "height": height, "samples": samples})
    meta["planned"] = [f"{n:,} flakes" for n in counts]
    capacity = max(counts)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "render_bench.toml"
        path.write_text(SCENE.format(dt=1.0 / 60.0, capacity=capacity, samples=samples))
        player = Player(path, size=(width, height), headless=True)
        try:
            rc = player.rc
            rc.sync_timing = True
            renderer = _gl_renderer()
            up = upload_ms(100_000)
            for name in ("debug_bounds", "debug_grid", "debug_velocity"):
                player.scene.schedule.set_enabled(name, True)
            for n in counts:
                _spawn(player, n)
                parts: dict[str, list[float]] = {p: [] for p in PASSES}
                overlay_entries = [e for e in player.scene.schedule.entries if "debug" in e.sets and e.enabled]
                per_overlay: dict[str, list[float]] = {e.name: [] for e in overlay_entries}
                totals = []
                for i in range(warmup + frames):
                    t0 = time.perf_counter()
                    player.frame(1.0 / 60.0)
                    from pyglet import gl

                    gl.glFinish()
                    total = (time.perf_counter() - t0) * 1e3
                    player.window.flip()
                    if i >= warmup:
                        totals.append(total)
                        for p in PASSES:
                            parts[p].append(rc.pass_ms.get(p, 0.0))
                        for e in overlay_entries:  # glFinish-bounded too (the overlay timer syncs)
                            per_overlay[e.name].append(e.last_ms)
                ms = {p: round(statistics.median(v), 3) for p, v in parts.items()}
                frame_ms = statistics.median(totals)
                results.append({
                    "flakes": n, "frames": frames, "ms": ms, "frame_ms": round(frame_ms, 2),
                    "overlay_ms": {k: round(statistics.median(v), 3) for k, v in per_overlay.items()},
                    "fps": round(1e3 / frame_ms, 1),
                })
                meta["done"].append(f"{n:,} flakes")
                print(_row(n, ms, frame_ms), flush=True)
                print("          overlays: " + ", ".join(f"{k} {v:.1f}" for k, v in results[-1]["overlay_ms"].items()))
        finally:
            player.close()
    out = {
        **meta,
        "complete": True,
        "benchmark": "render",
        "width": width,
        "height": height,
        "msaa_samples": samples,
        "renderer": renderer,
        "warmup_frames": warmup,
        "timing": "median ms per frame part, glFinish before and after each pass",
        "results": results,
        "upload_100k_ms": round(up, 4),
        "upload_100k_under_1ms": up < 1.0,
    }
    print(f"upload of 100k positions by pointer: {up:.3f} ms (bound: 1 ms) on {renderer}")
    if out_dir is not None:  # atomic, and only now: a render.json is always a whole run
        write_json(Path(out_dir) / "render.json", out)
    return out


def _gl_renderer() -> str:
    import ctypes

    from pyglet import gl

    ptr = gl.glGetString(gl.GL_RENDERER)
    return ctypes.cast(ptr, ctypes.c_char_p).value.decode() if ptr else "unknown"


def _row(n: int, ms: dict[str, float], frame_ms: float) -> str:
    parts = "  ".join(f"{p} {ms[p]:7.2f}" for p in PASSES)
    return f"{n:>8,} flakes  {parts}  | frame {frame_ms:7.1f} ms"


def main(argv: list[str] | None = None) -> int:
    from benchmarks.args import StudyParser, int_at_least, one_line, size
    from engine.errors import LawineError

    prog = "python -m benchmarks.render"
    parser = StudyParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1k and 10k flakes, fewer frames")
    parser.add_argument("--out", type=Path, default=None, help="folder for render.json")
    parser.add_argument("--size", type=size, default=(1280, 720), help="WIDTHxHEIGHT (default 1280x720)")
    parser.add_argument("--samples", type=int_at_least(0), default=0,
                        help="MSAA samples per pixel (headless default 0)")
    parser.add_argument("--repeats", type=int_at_least(5), default=None,
                        help=f"timed frames per flake count (default {FRAMES}, {QUICK_FRAMES} with --quick)")
    args = parser.parse_args(argv)
    (w, h) = args.size
    try:
        if args.out is not None:  # refused before the run, not after it
            from benchmarks.cli import check_out

            check_out(args.out)
        run_render_bench(out_dir=args.out, quick=args.quick, repeats=args.repeats, width=w, height=h,
                         samples=args.samples)
    except LawineError as err:
        return one_line(prog, err)
    return 0


if __name__ == "__main__":
    sys.exit(main())
