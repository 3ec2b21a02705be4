"""The one runner of the studies: the same results, in item order, serially and in processes."""
import pytest

from cosim.errors import CosimError
from cosim.studies.runner import run_all


def square_minus_attempt(x, attempt):
    return x * x - attempt


def test_serial_and_processes_give_the_results_in_item_order():
    items = [5, 1, 4, 2, 3]
    seen = []
    serial = run_all(square_minus_attempt, items, progress=lambda done, total, r: seen.append((done, total, r)))
    assert serial == [24, 0, 15, 3, 8]
    assert [d for d, _, _ in seen] == [1, 2, 3, 4, 5] and all(t == 5 for _, t, _ in seen)
    info = {}
    assert run_all(square_minus_attempt, items, backend="processes", jobs=2, info=info) == serial
    assert info["scheduler"] == "2 processes"


def test_unknown_backend_is_refused():
    with pytest.raises(CosimError, match="runner backend 'threads': expected one of serial, processes, dask"):
        run_all(square_minus_attempt, [1], backend="threads")
