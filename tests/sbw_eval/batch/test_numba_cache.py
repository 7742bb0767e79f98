"""The batch drops numba's disk cache when any compiled source changed, and only then."""

from sbw_eval.batch.engine import COMPILED_SOURCE_DIRS, compiled_sources_digest, refresh_numba_cache


def _tree(root):
    for folder in COMPILED_SOURCE_DIRS:
        (root / folder / "__pycache__").mkdir(parents=True)
        (root / folder / "mod.py").write_text("x = 1\n")
        (root / folder / "__pycache__" / "mod.f-1.py311.nbi").write_bytes(b"index")
        (root / folder / "__pycache__" / "mod.f-1.py311.1.nbc").write_bytes(b"code")
        (root / folder / "__pycache__" / "mod.cpython-311.pyc").write_bytes(b"pyc")


def _cached(root):
    return sorted(p.name for p in root.rglob("*.nb[ic]"))


def test_cache_dropped_on_a_source_edit_in_any_compiled_file(tmp_path):
    _tree(tmp_path)
    stamp = tmp_path / "stamp"
    assert refresh_numba_cache(tmp_path, stamp)  # no stamp yet: the cache is not trusted
    assert _cached(tmp_path) == []
    assert len(list(tmp_path.rglob("*.pyc"))) == len(COMPILED_SOURCE_DIRS)  # only numba's files
    assert stamp.read_text().strip() == compiled_sources_digest(tmp_path)
    extra = tmp_path / COMPILED_SOURCE_DIRS[0] / "__pycache__" / "mod.g-2.py311.nbi"
    extra.write_bytes(b"index")
    assert not refresh_numba_cache(tmp_path, stamp)  # unchanged sources: the cache is kept
    assert _cached(tmp_path) == ["mod.g-2.py311.nbi"]
    (tmp_path / COMPILED_SOURCE_DIRS[-1] / "mod.py").write_text("x = 2\n")  # another file
    assert refresh_numba_cache(tmp_path, stamp)
    assert _cached(tmp_path) == []
