"""The C-level flush of `plugin.stdout_to_stderr` through the libc handle loaded once."""

from __future__ import annotations

import ctypes
from pathlib import Path

import pytest

from sbw_eval.stack.controllers import plugin


def test_libc_is_loaded_once() -> None:
    assert plugin._libc() is not None
    assert plugin._libc() is plugin._libc()


def test_cached_libc_flush_still_flushes_c_streams(tmp_path: Path) -> None:
    """``fflush(NULL)`` through the kept handle writes out a C stream's buffer."""
    libc = ctypes.CDLL(None)
    libc.fopen.restype = ctypes.c_void_p
    libc.fopen.argtypes = [ctypes.c_char_p, ctypes.c_char_p]
    libc.fputs.argtypes = [ctypes.c_char_p, ctypes.c_void_p]
    libc.fclose.argtypes = [ctypes.c_void_p]
    path = tmp_path / "c_stream.txt"
    stream = libc.fopen(str(path).encode(), b"w")
    assert stream
    try:
        for text in ("first", "second"):  # the second time with the handle already kept
            libc.fputs(text.encode(), stream)  # held in the stream's buffer
            assert not path.read_text().endswith(text)
            plugin._flush_c_stdio()
            assert path.read_text().endswith(text)
    finally:
        libc.fclose(stream)


def test_c_output_inside_goes_to_stderr(capfd: pytest.CaptureFixture[str]) -> None:
    libc = ctypes.CDLL(None)
    for _ in range(2):
        libc.printf(b"before")
        with plugin.stdout_to_stderr():
            libc.printf(b"inside")
        out, err = capfd.readouterr()
        assert (out, err) == ("before", "inside")
