"""A disk-backed, column-major store of an episode's 1 kHz kernel output.

An hour at 1 kHz is 3.6 million samples of :data:`~sbw_eval.stack.kernel.N_OUT`
float64 outputs, about 1 GB: far more than a batch worker should hold.  A
:class:`SampleSpool` takes the output a decision at a time
(:meth:`SampleSpool.append`), keeps one block of ``block_rows`` samples in
memory and writes each full block to an unlinked temporary file, column by
column, so that one column of any sample range is read back with one
``pread`` per block it spans and no other column enters memory.  The file has
no name on disk (:func:`tempfile.TemporaryFile`): nothing is left behind when
the process ends, however it ends; the operating system's page cache, not the
process, holds what was read recently.

The values are the float64 bits the kernel wrote (no conversion, no
compression), so anything computed from a spool equals what the same code
computes from the in-memory array.  The spool answers the indexing that the
scorer and the history table use (``spool[a:b, j]``, ``spool[a:b:s, j]``,
``spool[rows, j]`` with an integer array, ``spool[i]``, ``spool[a:b]``) and
converts to a full array with :func:`numpy.asarray` where a caller really wants
the whole of it.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np
import numpy.typing as npt

from sbw_eval.errors import ParameterError

FloatArray = npt.NDArray[np.float64]

DEFAULT_BLOCK_ROWS = 20_000
"""Samples per written block (20 s at 1 kHz, 5.4 MB of buffer for 34 outputs) [-]."""

_ITEM = np.dtype(np.float64).itemsize


class SampleSpool:
    """An append-only ``(n, n_columns)`` float64 table kept on disk by column blocks.

    Parameters
    ----------
    n_columns
        Columns per sample [-], >= 1.
    block_rows
        Samples per block written to disk [-], >= 1.
    directory
        Folder of the unlinked temporary file (``None``: the system's temporary folder).

    Notes
    -----
    Block ``b`` holding ``m`` samples starting at sample ``s_b`` is written
    at byte ``o_b`` as ``n_columns`` runs of ``m`` values; value ``(k, j)``
    with ``s_b <= k < s_b + m`` is at ``o_b + (j·m + k − s_b)·8``.  The samples
    not yet written (the current block) are read from the buffer.
    """

    def __init__(
        self, n_columns: int, block_rows: int = DEFAULT_BLOCK_ROWS, directory: str | None = None
    ) -> None:
        if not (isinstance(n_columns, int) and n_columns >= 1):
            raise ParameterError("n_columns", f"must be an integer >= 1, got {n_columns!r}")
        if not (isinstance(block_rows, int) and block_rows >= 1):
            raise ParameterError("block_rows", f"must be an integer >= 1, got {block_rows!r}")
        self._cols = n_columns
        self._block = block_rows
        self._buf = np.empty((n_columns, block_rows))  # column-major block being filled
        self._fill = 0
        self._starts: list[int] = []  # first sample of each written block
        self._offsets: list[int] = []  # its byte offset in the file
        self._rows: list[int] = []  # its sample count
        self._written = 0  # samples on disk
        self._file = tempfile.TemporaryFile(dir=directory)
        self._fd = self._file.fileno()
        self._end = 0  # bytes written

    # ------------------------------------------------------------------ array protocol
    @property
    def shape(self) -> tuple[int, int]:
        """``(samples, columns)`` [-]."""
        return (self._written + self._fill, self._cols)

    @property
    def ndim(self) -> int:
        """Always 2."""
        return 2

    @property
    def dtype(self) -> np.dtype[np.float64]:
        """Always float64."""
        return np.dtype(np.float64)

    def __len__(self) -> int:
        """Number of samples."""
        return self.shape[0]

    def __array__(self, dtype: Any = None, copy: Any = None) -> FloatArray:
        """The whole table in memory (every column read)."""
        out = self.rows(0, len(self))
        return out if dtype is None else out.astype(dtype)

    # ------------------------------------------------------------------ writing
    def append(self, rows: FloatArray) -> None:
        """Append ``(m, n_columns)`` samples (copied).

        Raises
        ------
        ParameterError
            If ``rows`` is not ``(m, n_columns)`` (field ``rows``).
        """
        a = np.asarray(rows, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != self._cols:
            raise ParameterError("rows", f"must be (m, {self._cols}), got {a.shape}")
        done = 0
        while done < a.shape[0]:
            take = min(a.shape[0] - done, self._block - self._fill)
            self._buf[:, self._fill : self._fill + take] = a[done : done + take].T
            self._fill += take
            done += take
            if self._fill == self._block:
                self._flush()

    def _flush(self) -> None:
        """Write the buffered block to the file."""
        m = self._fill
        if m == 0:
            return
        self._starts.append(self._written)
        self._offsets.append(self._end)
        self._rows.append(m)
        block = self._buf if m == self._block else np.ascontiguousarray(self._buf[:, :m])
        view = block.data.cast("B")
        pos = 0
        while pos < len(view):
            pos += os.pwrite(self._fd, view[pos:], self._end + pos)
        self._end += m * self._cols * _ITEM
        self._written += m
        self._fill = 0

    def close(self) -> None:
        """Release the file (its space is freed); the spool is empty afterwards."""
        self._file.close()
        self._starts, self._offsets, self._rows = [], [], []
        self._written = self._fill = 0

    # ------------------------------------------------------------------ reading
    def column(self, j: int, start: int = 0, stop: int | None = None) -> FloatArray:
        """Column ``j`` over samples ``start:stop`` (a new array).

        Raises
        ------
        ParameterError
            If ``j`` is not a column index (field ``column``).
        """
        if not (0 <= j < self._cols):
            raise ParameterError("column", f"must be in [0, {self._cols}), got {j}")
        start, stop, _ = slice(start, stop).indices(len(self))
        out = np.empty(max(stop - start, 0))
        if out.size == 0:
            return out
        for s_b, o_b, m in zip(self._starts, self._offsets, self._rows, strict=True):
            lo, hi = max(start, s_b), min(stop, s_b + m)
            if lo >= hi:
                continue
            target = out[lo - start : hi - start].data.cast("B")
            offset = o_b + (j * m + lo - s_b) * _ITEM
            got = 0
            while got < len(target):
                n = os.preadv(self._fd, [target[got:]], offset + got)
                if n <= 0:
                    raise OSError(f"sample spool: short read at byte {offset + got}")
                got += n
        lo = max(start, self._written)
        if lo < stop:  # the part still in the buffer
            out[lo - start :] = self._buf[j, lo - self._written : stop - self._written]
        return out

    def rows(self, start: int, stop: int) -> FloatArray:
        """Samples ``start:stop`` of every column, ``(m, n_columns)`` (a new array)."""
        start, stop, _ = slice(start, stop).indices(len(self))
        out = np.empty((max(stop - start, 0), self._cols))
        for j in range(self._cols):
            out[:, j] = self.column(j, start, stop)
        return out

    def __getitem__(self, key: Any) -> FloatArray:
        """``spool[rows]`` or ``spool[rows, j]``; ``rows`` an int, a slice or an int array."""
        if isinstance(key, tuple):
            if len(key) != 2:
                raise ParameterError("index", f"takes (rows, column), got {len(key)} parts")
            rows_key, col = key
        else:
            rows_key, col = key, None
        if col is not None and not isinstance(col, int | np.integer):
            raise ParameterError("index", f"column must be an integer, got {col!r}")
        n = len(self)
        if isinstance(rows_key, int | np.integer):
            i = int(rows_key) + (n if rows_key < 0 else 0)
            if not 0 <= i < n:
                raise IndexError(f"sample {rows_key} out of range for {n} samples")
            row = self.rows(i, i + 1)[0]
            return row if col is None else row[int(col)]
        if isinstance(rows_key, slice):
            start, stop, step = rows_key.indices(n)
            if step < 0:
                raise ParameterError("index", "a negative row step is not supported")
            part = self.rows(start, stop) if col is None else self.column(int(col), start, stop)
            return part if step == 1 else part[::step].copy()  # a copy frees the rest
        idx = np.asarray(rows_key)
        if idx.dtype.kind not in "iu" or idx.ndim != 1:
            raise ParameterError("index", "rows must be an int, a slice or a 1-D integer array")
        idx = np.where(idx < 0, idx + n, idx)
        if idx.size == 0:
            return np.empty(0) if col is not None else np.empty((0, self._cols))
        lo, hi = int(idx.min()), int(idx.max()) + 1
        if lo < 0 or hi > n:
            raise IndexError(f"sample index out of range for {n} samples")
        if col is None:
            return self.rows(lo, hi)[idx - lo]
        return self.column(int(col), lo, hi)[idx - lo]
