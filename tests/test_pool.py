"""The per-episode worker pool (magvla_data/pool.py): workers fork from a fork server that imported their modules."""

import sys

from magvla_data.pool import PRELOAD, process_pool


def _loaded(_: int) -> list[bool]:
    return [name in sys.modules for name in PRELOAD[1:]]


def test_workers_start_with_the_episode_readers_already_imported() -> None:
    # this module imports neither reader: a worker has them only if the fork server imported them before it forked
    assert "magvla_data.dataset.collect" not in PRELOAD[:1]
    with process_pool(2) as pool:
        assert list(pool.map(_loaded, range(4))) == [[True, True]] * 4
