"""Tests for ``carryjax.run.tiles``: a fit's plan of tiles holds every run, the layout puts
the active runs in the cheapest tiles, and a chunk steps only the tiles it must."""

import itertools

import numpy as np
import pytest

from carryjax.run import tiles


def _active(n_slots, runs):
    active = np.zeros(n_slots, bool)
    active[list(runs)] = True
    return active


def test_plan__tiles_of_tile_runs_then_one_of_each_power_of_two_below():
    assert tiles.plan(25, 1, 8).widths == (8, 8, 8, 4, 2, 1)
    assert tiles.plan(10, 2, 8).widths == (5, 4, 2, 1)  # 5 runs a device: one tile of 5
    assert tiles.plan(32, 2, 8).widths == (8, 8, 4, 2, 1)
    assert tiles.plan(1, 1, 8).widths == (1,)
    assert tiles.plan(3, 2, None).widths == (2,)  # None: a device's runs in one tile
    assert tiles.plan(25, 1, 8).segments == ((8, 0, 3), (4, 24, 1), (2, 28, 1), (1, 30, 1))
    assert tiles.plan(25, 1, 8).starts == (0, 8, 16, 24, 28, 30)


@pytest.mark.parametrize("tile", [1, 2, 3, 5, 6, 8, None])
def test_plan__every_device_has_a_slot_for_each_of_its_runs(tile):
    for n_runs, n_dev in itertools.product(range(1, 70), (1, 2, 3)):
        plan = tiles.plan(n_runs, n_dev, tile)
        assert plan.per_device >= -(-n_runs // n_dev), (n_runs, n_dev, tile)
        assert max(plan.widths) <= (tile or n_runs)


def test_layout__active_runs_first_dealt_round_robin_over_devices():
    plan = tiles.plan(6, 2, 1)  # three tiles of one on each device
    active = np.array([False, True, False, True, True, False])
    order = tiles.layout(active, plan)
    # Device 0 holds slots 0-2, device 1 slots 3-5; active runs 1, 3, 4 first.
    np.testing.assert_array_equal(order, [1, 4, 2, 3, 0, 5])
    np.testing.assert_array_equal(np.sort(order), np.arange(6))


@pytest.mark.parametrize("n_runs,n_dev", [(25, 1), (50, 2), (10, 2), (32, 2), (7, 1)])
def test_layout__each_count_of_active_runs_in_tiles_no_dearer_than_one_width(n_runs, n_dev):
    # Against tiles of a single width (1, 2, 4 or 8, or the widest) over the same runs:
    # the plan's cover is never dearer, and every active run sits in a stepped tile.
    plan = tiles.plan(n_runs, n_dev, 8)
    rng = np.random.default_rng(n_runs)
    for n_active in range(1, n_runs + 1):
        runs = rng.choice(n_runs, n_active, replace=False)
        active = _active(plan.n_slots, runs)
        order = tiles.layout(active, plan)
        np.testing.assert_array_equal(np.sort(order), np.arange(plan.n_slots))
        per_dev = -(-n_active // n_dev)
        one_width = min(
            -(-per_dev // w) * (w + tiles.OVERHEAD) for w in {1, 2, 4, 8, plan.widths[0]}
        )
        assert tiles.cost(active[order], plan) <= one_width + 1e-9, n_active
        stepped = np.zeros(plan.per_device, bool)
        for width, start, count in tiles.stepped(active[order], plan):
            stepped[start : start + width * count] = True
        assert not (active[order].reshape(n_dev, -1) & ~stepped).any(), n_active


def test_layout__25_runs_take_three_tiles_of_8_and_the_tile_of_one():
    plan = tiles.plan(25, 1, 8)
    active = _active(plan.n_slots, range(25))
    order = tiles.layout(active, plan)
    assert tiles.stepped(active[order], plan) == [(8, 0, 3), (1, 30, 1)]
    lanes = 3 * (8 + tiles.OVERHEAD) + 1 + tiles.OVERHEAD
    assert tiles.cost(active[order], plan) == pytest.approx(lanes)


def test_next_layout__moves_only_when_the_next_chunk_is_cheaper():
    plan = tiles.plan(25, 1, 8)
    order = tiles.layout(_active(plan.n_slots, range(25)), plan)
    in_one = order[30]  # the run in the tile of one
    # It ends: the three tiles of 8 stay full, nothing to gain by moving.
    active = _active(plan.n_slots, [r for r in range(25) if r != in_one])
    assert tiles.next_layout(active, order, plan) is None
    # A run in a tile of 8 ends instead: 24 runs fit the tiles of 8, a move saves a tile.
    active = _active(plan.n_slots, [r for r in range(25) if r != order[0]])
    packed = tiles.next_layout(active, order, plan)
    assert packed is not None
    assert tiles.stepped(active[packed], plan) == [(8, 0, 3)]


def test_stepped__a_segment_runs_when_any_device_has_a_busy_tile_in_it():
    plan = tiles.plan(4, 2, 8)  # a tile of 2 and one of 1 on each device
    active_in_slots = np.array([False, False, True, True, True, False])
    assert tiles.stepped(active_in_slots, plan) == [(2, 0, 1), (1, 2, 1)]
    assert tiles.cost(active_in_slots, plan) == pytest.approx(2 + tiles.OVERHEAD)
    # Only the second of three tiles of 8 holds an active run: their segment runs.
    plan = tiles.plan(25, 1, 8)
    assert tiles.stepped(_active(plan.n_slots, [10]), plan) == [(8, 0, 3)]
