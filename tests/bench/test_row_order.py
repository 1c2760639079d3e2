"""The row-order study runs all three orders (its timings are not asserted: benchmarks measure speed)."""

from __future__ import annotations


def test_the_row_order_study_times_all_three_orders(monkeypatch):
    import systems.broadphase as bp
    from benchmarks import row_order

    monkeypatch.setattr(bp, "SORT_MIN", 0)
    rows = {order: row_order.time_order(800, order, steps=5, warmup=1) for order in row_order.ORDERS}
    assert all(r["step_ms"] > 0 and r["narrowphase_ms"] > 0 for r in rows.values())
