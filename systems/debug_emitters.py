"""Debug overlay F8: the regions emitters spawn particles in, as wire boxes.

Each :class:`components.emitter.Emitter` component is asked for its region by
:func:`emitter_box`: a ``box()`` method or ``lo``/``hi`` attributes give the
box directly; ``center`` (or ``position``) with ``size`` (full edges),
``half_extent`` or ``radius`` give a box around the centre. A sphere or disc
region is drawn as its bounding box.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from systems.debug_overlay import DebugOverlay, box_program


def emitter_box(e: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(lo, hi) in m of an emitter's spawn region, or None if it does not say."""
    box = getattr(e, "box", None)
    if callable(box):
        lo, hi = box()
        return np.asarray(lo, float), np.asarray(hi, float)
    if getattr(e, "lo", None) is not None and getattr(e, "hi", None) is not None:
        return np.asarray(e.lo, float), np.asarray(e.hi, float)
    centre = getattr(e, "center", None)
    if centre is None:
        centre = getattr(e, "position", None)
    if centre is None:
        return None
    c = np.asarray(centre, float).reshape(3)
    for name, factor in (("half_extent", 1.0), ("size", 0.5), ("radius", 1.0)):
        v = getattr(e, name, None)
        if v is not None:
            half = np.broadcast_to(np.asarray(v, float) * factor, (3,))
            return c - half, c + half
    return c - 0.5, c + 0.5


def emitter_components(scene: Any) -> list[Any]:
    try:
        from components.emitter import Emitter
    except ImportError:
        return []
    return [e for _, (e,) in scene.components(Emitter)]


class DebugEmitters(DebugOverlay):
    """Emitter regions (F8)."""

    name = "debug_emitters"
    unique = True
    color = (0.3, 1.0, 0.3, 0.9)

    def available(self, rc: Any) -> bool:
        return any(emitter_box(e) is not None for e in emitter_components(self.scene))

    def draw(self, rc: Any, view_proj: np.ndarray) -> None:
        from engine.gl.buffers import Buffer
        from engine.gl.draw import WireBoxes

        boxes = [b for b in (emitter_box(e) for e in emitter_components(self.scene)) if b is not None]
        centres = rc.to_gpu(np.array([(lo + hi) / 2 for lo, hi in boxes]).reshape(-1, 3))
        halves = np.array([np.maximum((hi - lo) / 2, 1e-3) for lo, hi in boxes], np.float32)
        # Instance rows (centre, half = 1) scaled per axis by the half extents.
        rows = np.ascontiguousarray(np.column_stack([centres, np.ones(len(boxes), np.float32)]))
        scales = rc.resource("emitter-scales", Buffer)
        wires = rc.resource("emitter-boxes", lambda: WireBoxes(scales=scales))
        wires.instances.upload(rows)
        scales.upload(np.ascontiguousarray(halves))
        prog = box_program(rc).use()
        prog.mat4("u_view_proj", view_proj)
        prog.vec4("u_color", self.color)
        wires.draw(len(boxes))
