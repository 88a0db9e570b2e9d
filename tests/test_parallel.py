import pytest

from scenelabel.parallel import parallel_map


def _square(x):
    return x * x


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_parallel_map_keeps_order(n_jobs):
    assert parallel_map(_square, range(7), n_jobs=n_jobs) == [x * x for x in range(7)]


def test_parallel_map_on_a_local_dask_cluster():
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        assert parallel_map(_square, range(5), scheduler=cluster.scheduler_address) == [0, 1, 4, 9, 16]


def test_a_scheduler_without_dask_distributed_is_one_clear_error(monkeypatch):
    from scenelabel.errors import InvalidInputError

    monkeypatch.setitem(__import__("sys").modules, "dask.distributed", None)  # makes the import fail
    with pytest.raises(InvalidInputError, match=r"scenelabel\[distributed\]"):
        parallel_map(_square, range(3), scheduler="tcp://127.0.0.1:1")


def _slow_square(x):
    import time

    time.sleep(0.3)
    return x * x


def test_parallel_imap_draws_a_stream_lazily_and_keeps_order():
    from scenelabel.parallel import parallel_imap

    drawn = []

    def stream():
        for i in range(20):
            drawn.append(i)
            yield i

    results = parallel_imap(_slow_square, stream(), n_jobs=2)
    assert next(results) == 0
    assert len(drawn) < 20  # two workers cannot have finished 16 items of 0.3 s while the first ran
    assert list(results) == [x * x for x in range(1, 20)]
    assert len(drawn) == 20


def test_costliest_items_go_first_and_results_keep_input_order():
    from scenelabel.parallel import parallel_imap

    items = [1, 5, 2, 9, 3]
    results = list(parallel_imap(_started_and_square, items, n_jobs=2, cost=lambda x: x))
    assert [square for square, _ in results] == [x * x for x in items]
    started = dict(zip(items, (when for _, when in results)))
    # The workers draw from one queue in the order of cost: 9 and 5 first, whatever the workers' start-up.
    assert max(started[9], started[5]) <= min(started[3], started[2], started[1])


def _started_and_square(x):
    import time

    when = time.time()
    time.sleep(0.05 * x)
    return x * x, when
