"""The fast QP's per-batch work arrays: agents solved together equal agents solved one by one,
and the in-place sort of short crossing lists is a stable argsort."""

import numpy as np
import pytest

from racbf.control import fast_qp

LOWER, UPPER = np.array([-9.0, -0.5]), np.array([3.0, 0.5])


@pytest.mark.parametrize("rows", [1, 4, 24])
def test_a_batch_equals_its_agents_solved_alone(rows):
    r = np.random.default_rng(rows)
    batch = 300
    a = r.normal(0.0, 1.0, (batch, rows, 2))
    b = r.normal(0.0, 2.0, (batch, rows))
    twin = r.random((batch, rows)) < 0.2  # duplicates of the first row (lines on lines)
    a[twin] = np.broadcast_to(a[:, :1], a.shape)[twin]
    b[twin] = np.broadcast_to(b[:, :1], b.shape)[twin]
    mask = r.random((batch, rows)) < 0.85
    u_des = r.normal(0.0, 2.0, (batch, 2))
    together = fast_qp.solve_batch(u_des, a, b, mask, LOWER, UPPER, 1e3)
    alone = np.concatenate(
        [
            fast_qp.solve_batch(
                u_des[p : p + 1], a[p : p + 1], b[p : p + 1], mask[p : p + 1], LOWER, UPPER, 1e3
            )
            for p in range(batch)
        ]
    )
    assert np.array_equal(together, alone)
    assert ((together >= LOWER - 1e-12) & (together <= UPPER + 1e-12)).all()  # in the box


def test_short_lists_are_sorted_as_a_stable_argsort():
    r = np.random.default_rng(0)
    order = np.empty(fast_qp._SMALL_SORT, np.int64)
    for count in range(fast_qp._SMALL_SORT + 1):
        keys = r.integers(0, 4, fast_qp._SMALL_SORT).astype(float)  # many ties
        fast_qp._insertion_argsort(keys, count, order)
        assert np.array_equal(order[:count], np.argsort(keys[:count], kind="stable"))


def test_threaded_batches_equal_the_serial_pass():
    """The threaded pass (batches of 2·CHUNK problems and more) gives the serial pass's u and
    slack bit for bit, with per-problem weights and boxes."""
    r = np.random.default_rng(7)
    batch, rows = 2 * fast_qp.CHUNK + 37, 9
    args = [
        r.normal(0.0, 2.0, (batch, 2)),
        r.normal(0.0, 1.0, (batch, rows, 2)),
        r.normal(0.0, 2.0, (batch, rows)),
        r.random((batch, rows)) < 0.8,
        np.tile(LOWER, (batch, 1)) * r.uniform(0.5, 1.0, (batch, 1)),
        np.tile(UPPER, (batch, 1)),
        np.sqrt(r.uniform(0.2, 5.0, (batch, 2))),
        1e3,
    ]
    outputs = []
    for solve in (fast_qp._solve_all, fast_qp._solve_all_threaded):
        u, slack = np.empty((batch, 2)), np.empty((batch, rows))
        solve(*args, u, slack)
        outputs.append((u, slack))
    assert outputs[0][0].tobytes() == outputs[1][0].tobytes()
    assert outputs[0][1].tobytes() == outputs[1][1].tobytes()
