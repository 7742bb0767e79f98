"""Provenance of a batch folder: recorded, printed, checked on resume; run records sealed.

The batch manifest ``.sbw-batch/manifest.json`` holds the provenance (code
digest, versions, CPU, BLAS) a batch was begun with; a resume with another is
refused in one line naming what differs unless ``--allow-mixed-provenance``,
and then each run record names where it came from and the report lists both.
A run record edited by hand no longer matches its checksum and is rerun.
The lock and the engine's state folder are never followed through a link.
"""

import hashlib
import json
import os
from pathlib import Path

import pytest

from reports.report import write_report
from sbw_eval.batch import provenance
from sbw_eval.batch.engine import run_batch
from sbw_eval.batch.folder_guard import open_lock_file
from sbw_eval.cli import main
from sbw_eval.errors import ConfigFileError

ROAD = """
name = "short_road"
env = "road"
duration_s = 1.0

[speed]
kph = 50.0

[[segments]]
length_m = 400.0
surface = "dry"
"""


def _sweep(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "road.toml").write_text(ROAD)
    path = folder / "tiny.toml"
    path.write_text('name = "tiny"\nscenarios = ["road.toml"]\nseeds = [0, 1]\n')
    return path


def _manifest(out: Path) -> dict:
    return json.loads((out / ".sbw-batch" / "manifest.json").read_text())


def _records(out: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))}


def _elsewhere(monkeypatch: pytest.MonkeyPatch, **changes: str) -> dict:
    """Make this process's provenance another machine's (or another code version's)."""
    other = {**provenance.current_provenance(), **changes}
    monkeypatch.setattr(provenance, "current_provenance", lambda: other)
    return other


# ------------------------------------------------------------------ the provenance itself
def test_the_provenance_names_code_libraries_cpu_and_blas():
    p = provenance.current_provenance()
    for key in ("source_digest", "package_version", "python", "numpy", "numba", "cpu", "blas"):
        assert p[key], key
    assert len(p["source_digest"]) == 64
    assert {b["library"] for b in p["blas"]} >= {"numpy"}
    assert all(b["internal_api"] and b["version"] for b in p["blas"])
    json.dumps(p, allow_nan=False)  # a plain JSON object


def test_the_source_digest_ignores_caches_and_follows_the_sources(tmp_path):
    pkg = tmp_path / "sbw_eval"
    (pkg / "__pycache__").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "data.json").write_text("{}")
    first = provenance.source_digest(tmp_path, ["sbw_eval"])
    (pkg / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"\0cache")
    (pkg / "__pycache__" / "a.f-1.py311.nbi").write_bytes(b"\0numba")
    (pkg / "notes.txt").write_text("not a source")
    assert provenance.source_digest(tmp_path, ["sbw_eval"]) == first
    (pkg / "a.py").write_text("x = 2\n")
    assert provenance.source_digest(tmp_path, ["sbw_eval"]) != first


def test_the_source_digest_is_the_same_for_a_copy_of_the_checkout_elsewhere(tmp_path):
    import shutil

    for package in provenance.PACKAGES:
        shutil.copytree(
            provenance.PROJECT_ROOT / package,
            tmp_path / package,
            ignore=shutil.ignore_patterns("*.nbi", "*.nbc"),  # another machine's caches differ
        )
    assert provenance.source_digest(tmp_path) == provenance.source_digest()


def test_the_inputs_of_a_run_are_hashed_shipped_and_users_files_alike(tmp_path):
    from scenarios.schema import load_scenario

    net, route = tmp_path / "my.net.xml", tmp_path / "my.rou.xml"
    net.write_text("<net/>")
    route.write_text("<routes/>")
    scenario = tmp_path / "s.toml"
    scenario.write_text(
        'name = "s"\nenv = "sumo"\nduration_s = 1.0\n[speed]\nkph = 50.0\n'
        '[network]\nnet_file = "my.net.xml"\nroute_file = "my.rou.xml"\n'
    )
    inputs = provenance.run_inputs(load_scenario(scenario))
    assert inputs["sbw_eval/data/steering_table.json"]
    import hashlib

    assert inputs[str(net.resolve())] == hashlib.sha256(b"<net/>").hexdigest()
    route.write_text("<routes><!-- changed --></routes>")
    assert (
        provenance.run_inputs(load_scenario(scenario))[str(route.resolve())]
        != inputs[str(route.resolve())]
    )


def test_a_sealed_record_detects_any_edit():
    rec = provenance.seal({"episode": {"duration_s": 1.0, "n_segments": 1}, "wall_s": 0.5})
    assert provenance.is_sealed(rec)
    edited = json.loads(json.dumps(rec).replace('"duration_s": 1.0', '"duration_s": 1.5'))
    assert not provenance.is_sealed(edited)
    assert not provenance.is_sealed({k: v for k, v in rec.items() if k != "record_sha256"})


# ------------------------------------------------------------------ the lock and the state folder
def test_a_symlinked_lock_is_refused_and_its_target_untouched(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("do not truncate me")
    (tmp_path / "state").mkdir()
    lock = tmp_path / "state" / "lock"
    lock.symlink_to(target)
    with pytest.raises(ConfigFileError, match="symbolic link"):
        open_lock_file(lock)
    assert target.read_text() == "do not truncate me"


@pytest.mark.slow
def test_a_batch_with_a_symlinked_lock_or_state_folder_is_one_line_exit_2(tmp_path, capsys):
    sweep = _sweep(tmp_path)
    precious = tmp_path / "precious.txt"
    precious.write_text("keep")
    out = tmp_path / "out"
    (out / ".sbw-batch").mkdir(parents=True)
    (out / ".sbw-batch" / "lock").symlink_to(precious)
    assert main(["batch", str(sweep), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lock" in err[0] and "symbolic link" in err[0], err
    assert precious.read_text() == "keep"

    state = tmp_path / "state-elsewhere"
    state.mkdir()
    out2 = tmp_path / "out2"
    out2.mkdir()
    (out2 / ".sbw-batch").symlink_to(state, target_is_directory=True)
    assert main(["batch", str(sweep), "--out", str(out2)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ".sbw-batch" in err[0] and "symbolic link" in err[0], err
    assert list(state.iterdir()) == []


# ------------------------------------------------------------------ batches
@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished batch of two runs (copied by the tests that change it)."""
    root = tmp_path_factory.mktemp("prov")
    sweep = _sweep(root)
    out = root / "out"
    summary = run_batch(sweep, out)
    assert summary.failed == 0 and summary.ran == 2
    return sweep, out


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst, symlinks=True)
    return dst


@pytest.mark.slow
def test_the_manifest_and_every_record_carry_the_provenance(done, capsys):
    sweep, out = done
    manifest = _manifest(out)
    here = provenance.current_provenance()
    assert manifest["provenance"] == here
    assert list(manifest["provenances"]) == [provenance.provenance_id(here)]
    for rec in _records(out).values():
        assert rec["provenance"] == provenance.provenance_id(here)
        assert "sbw_eval/data/steering_table.json" in rec["inputs"]
        assert provenance.is_sealed(rec)
    assert main(["batch", str(sweep), "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["skipped"] == 2 and printed["provenance"] == json.loads(json.dumps(here))


@pytest.mark.slow
@pytest.mark.parametrize(
    "change", [{"source_digest": "0" * 64}, {"cpu": "Intel(R) Xeon(R) Other CPU"}]
)
def test_a_resume_with_another_provenance_is_refused_naming_what_differs(
    done, tmp_path, monkeypatch, capsys, change
):
    sweep, ref = done
    out = _copy(ref, tmp_path / "out")
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    _elsewhere(monkeypatch, **change)
    assert main(["batch", str(sweep), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    (key,) = change
    assert len(err) == 1 and err[0].startswith("error: ") and f"{key}: here" in err[0], err
    assert "--allow-mixed-provenance" in err[0]
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != "lock"}
    assert after == {p: d for p, d in before.items() if p.name != "lock"}


@pytest.mark.slow
def test_with_the_flag_a_mixed_resume_goes_on_and_the_report_lists_both(
    done, tmp_path, monkeypatch
):
    sweep, ref = done
    out = _copy(ref, tmp_path / "out")
    first = provenance.provenance_id(provenance.current_provenance())
    rerun = sorted(_records(out))[0]
    (out / "runs" / f"{rerun}.json").unlink()  # this run is made again, elsewhere
    other = _elsewhere(monkeypatch, cpu="Intel(R) Xeon(R) Other CPU")
    second = provenance.provenance_id(other)
    summary = run_batch(sweep, out, allow_mixed_provenance=True)
    assert summary.ran == 1 and summary.skipped == 1
    assert summary.provenance is not None and set(summary.provenance["provenances"]) == {
        first,
        second,
    }
    records = _records(out)
    assert records[rerun]["provenance"] == second
    assert {r["provenance"] for k, r in records.items() if k != rerun} == {first}
    assert set(_manifest(out)["provenances"]) == {first, second}
    md, _ = write_report(out)
    text = md.read_text()
    assert f"{first} (1 run)" in text and f"{second} (1 run)" in text
    assert f"{second}: {rerun}" in text and "cpu (differs)" in text


@pytest.mark.slow
def test_a_run_record_whose_episode_numbers_were_edited_is_rerun(done, tmp_path):
    sweep, ref = done
    out = _copy(ref, tmp_path / "out")
    path = sorted((out / "runs").glob("*.json"))[0]
    original = json.loads(path.read_text())
    edited = json.loads(path.read_text())
    edited["episode"]["max_abs_lateral_offset_m"] = 123.0
    edited["episode"]["duration_s"] = 0.5
    path.write_text(json.dumps(edited, indent=1, sort_keys=True))
    summary = run_batch(sweep, out)
    assert summary.ran == 1 and summary.skipped == 1
    assert json.loads(path.read_text())["episode"] == original["episode"]


@pytest.mark.slow
def test_a_folder_without_provenance_is_refused_unless_the_flag_is_given(done, tmp_path):
    sweep, ref = done
    out = _copy(ref, tmp_path / "out")
    os.remove(out / ".sbw-batch" / "manifest.json")  # as a folder of an older sbw-eval
    with pytest.raises(ConfigFileError, match="no provenance"):
        run_batch(sweep, out)
    assert run_batch(sweep, out, allow_mixed_provenance=True).skipped == 2
    assert _manifest(out)["provenance"] == provenance.current_provenance()


def _hashed_as_before(path):
    """What ``_hash_into`` gave before a file's entry was kept (resolved and hashed per call)."""
    out = {}
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for p in files:
        try:
            st = p.stat()
            out[provenance._name(p)] = provenance._sha256(
                str(p.resolve()), st.st_size, st.st_mtime_ns
            )
        except OSError as err:
            out[provenance._name(p)] = f"unreadable ({err.strerror})"
    return out


def test_an_input_files_kept_entry_is_the_one_hashed_each_time(tmp_path, monkeypatch):
    from sbw_eval.stack.steering_model import DEFAULT_TABLE_PATH

    folder = tmp_path / "bundle"
    (folder / "sub").mkdir(parents=True)
    (folder / "a.json").write_text("{}")
    (folder / "sub" / "b.bin").write_bytes(b"\0\1")
    mine = tmp_path / "mine.xml"
    mine.write_text("<net/>")
    link = tmp_path / "link.xml"
    link.symlink_to(mine)
    monkeypatch.chdir(tmp_path)
    paths = (DEFAULT_TABLE_PATH, folder, mine, link, Path("mine.xml"), tmp_path / "missing")
    for _ in range(2):  # the second time from the kept entries
        for path in paths:
            out: dict[str, str] = {}
            provenance._hash_into(out, path)
            assert out == _hashed_as_before(path)
    mine.write_text("<net><!-- changed --></net>")  # another size: hashed again
    out = {}
    provenance._hash_into(out, link)
    assert out == {str(mine.resolve()): hashlib.sha256(mine.read_bytes()).hexdigest()}
