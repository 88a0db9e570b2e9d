"""One place that maps work over local processes (joblib) or a Dask cluster.

Every parallel loop of scenelabel goes through :func:`parallel_map`, so that a user switches
from the two cores of a laptop to a cluster by giving a scheduler address and nothing else.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Iterator, Sequence, Sized

from scenelabel.errors import InvalidInputError
from scenelabel.progress import progress


def parallel_map(
    func: Callable[..., Any],
    items: Iterable[Any],
    *,
    n_jobs: int | None = 1,
    scheduler: str | None = None,
    desc: str | None = None,
    cost: Callable[[Any], float] | None = None,
) -> list[Any]:
    """Apply ``func`` to every item and return the results in input order.

    Parameters
    ----------
    func : callable
        A picklable function of one item.
    items : iterable
        The work items.
    n_jobs : int or None, default 1
        Local worker processes (joblib's convention: ``-1`` is all cores, ``1`` runs inline).
        Ignored when ``scheduler`` is given.
    scheduler : str or None
        Address of a running ``dask.distributed`` scheduler (``tcp://host:8786``); the work
        is submitted there. Needs the ``distributed`` extra (``pip install 'scenelabel[distributed]'``).
    desc : str or None
        Label of the progress bar.
    cost : callable, optional
        A function of an item: local workers take the costliest first (see :func:`parallel_imap`).

    Returns
    -------
    list
        ``[func(item) for item in items]``.

    Raises
    ------
    InvalidInputError
        If ``scheduler`` is given but dask.distributed is not installed.
    """
    items = list(items)
    return list(parallel_imap(func, items, n_jobs=n_jobs, scheduler=scheduler, desc=desc, total=len(items), cost=cost))


def parallel_imap(
    func: Callable[..., Any],
    items: Iterable[Any],
    *,
    n_jobs: int | None = 1,
    scheduler: str | None = None,
    desc: str | None = None,
    total: int | None = None,
    cost: Callable[[Any], float] | None = None,
) -> Iterator[Any]:
    """:func:`parallel_map` as an iterator: each result in input order as soon as it and those
    before it are done.

    Local workers draw ``items`` lazily, at most two per worker ahead of the results (joblib's
    ``pre_dispatch``), so a stream of large items (scenes with their frames) is never all held
    at once; a Dask scheduler is handed them all. ``total`` sizes the progress bar of an
    iterable without a length. Given ``cost`` (a function of an item), local workers take the
    costliest items first, so that no long one is left to run alone at the end (the items are
    then all drawn at once); the results still come in input order.
    """
    if total is None and isinstance(items, Sized):
        total = len(items)
    if scheduler is not None:
        yield from _dask_map(func, list(items), scheduler, desc)
        return
    if n_jobs in (None, 1) or (total is not None and total <= 1):
        yield from (func(item) for item in progress(items, total=total, desc=desc))
        return
    if cost is not None:
        items = list(items)
        order = sorted(range(len(items)), key=lambda i: -cost(items[i]))
        done: dict[int, Any] = {}
        results = zip(order, parallel_imap(func, [items[i] for i in order], n_jobs=n_jobs, desc=desc))
        for wanted in range(len(items)):
            while wanted not in done:
                position, result = next(results)
                done[position] = result
            yield done.pop(wanted)
        return
    from joblib import Parallel, delayed

    runner = Parallel(n_jobs=n_jobs, return_as="generator", pre_dispatch="2*n_jobs")
    yield from progress(runner(delayed(func)(item) for item in items), total=total, desc=desc)


def _dask_map(func: Callable[..., Any], items: Sequence[Any], scheduler: str, desc: str | None) -> list[Any]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise InvalidInputError(
            f"running on the Dask scheduler {scheduler} needs dask.distributed, which is not "
            "installed: pip install 'scenelabel[distributed]'"
        ) from None

    with Client(scheduler) as client:
        futures = client.map(func, items, pure=False)
        index = {future.key: i for i, future in enumerate(futures)}
        results: list[Any] = [None] * len(items)
        for future, result in progress(as_completed(futures, with_results=True), total=len(futures), desc=desc):
            results[index[future.key]] = result
        return results
