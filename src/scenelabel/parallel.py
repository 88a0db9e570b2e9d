"""One place that maps work over local processes (joblib) or a Dask cluster.

Every parallel loop of scenelabel goes through :func:`parallel_map`, so that a user switches
from the two cores of a laptop to a cluster by giving a scheduler address and nothing else.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Sequence

from scenelabel.errors import InvalidInputError
from scenelabel.progress import progress


def parallel_map(
    func: Callable[..., Any],
    items: Iterable[Any],
    *,
    n_jobs: int | None = 1,
    scheduler: str | None = None,
    desc: str | None = None,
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
    if scheduler is not None:
        return _dask_map(func, items, scheduler, desc)
    if n_jobs in (None, 1) or len(items) <= 1:
        return [func(item) for item in progress(items, total=len(items), desc=desc)]
    from joblib import Parallel, delayed

    runner = Parallel(n_jobs=n_jobs, return_as="generator")
    results = runner(delayed(func)(item) for item in items)
    return list(progress(results, total=len(items), desc=desc))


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
