"""The CSV reader's pyarrow → numpy step (``companion.logs.reading._numpy``), off the buffers."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from companion.logs.reading import _numpy


def test_a_sliced_float_chunk_keeps_its_values_and_its_nulls_become_nan() -> None:
    chunk = pa.array([1.0, None, 3.0, 4.0, None, 6.0, 7.0, 8.0, None, 10.0]).slice(1, 8)
    got = _numpy(chunk)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, [np.nan, 3.0, 4.0, np.nan, 6.0, 7.0, 8.0, np.nan])
    assert np.shares_memory(got, np.frombuffer(chunk.buffers()[1], dtype=np.float64)) is False


def test_a_sliced_label_chunk_gives_each_row_its_label() -> None:
    chunk = pa.array(["joining", "formation", "joining", "landing"]).dictionary_encode()
    got = _numpy(chunk.slice(1, 3))
    assert got.dtype == object
    assert got.tolist() == ["formation", "joining", "landing"]


def test_a_chunk_without_nulls_is_copied_whole() -> None:
    chunk = pa.array([0.5, 1.5, 2.5]).slice(1)
    assert _numpy(chunk).tolist() == [1.5, 2.5]
