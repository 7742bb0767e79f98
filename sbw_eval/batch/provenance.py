"""Where a batch's results come from: the code, the libraries, the machine and the input files.

A batch folder's numbers depend on more than its sweep: on the project's own
source, on the numerical libraries (numpy, numba and its LLVM, scipy's
LAPACK), on the CPU the compiled loop was compiled for and on the BLAS kernel
OpenBLAS picked for it, and on the files a run reads besides its scenario (a
SUMO network and routes, a policy bundle, a plug-in controller's module, the
steering-model table).  :func:`current_provenance` collects the first four as
one JSON object; :func:`run_inputs` the SHA-256 of every external file of one
run.

The batch manifest ``.sbw-batch/manifest.json`` (:func:`begin`) holds the
provenance the batch was begun with (``provenance``) and every provenance its
runs came from (``provenances``, keyed by :func:`provenance_id`); each run
record ``runs/<run_id>.json`` names its provenance and lists its inputs, and
carries the SHA-256 of its own canonical JSON (:func:`seal`), so a record
edited by hand is not trusted (:func:`is_sealed`) and the run is rerun.

A resume whose provenance differs from the folder's is refused with one line
naming what differs, unless ``allow_mixed`` (``--allow-mixed-provenance``);
then the new provenance is added to the manifest and the report lists which
runs came from which (see ``docs/provenance.md``).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import os
import platform
import stat
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from sbw_eval.batch.layout import batch_manifest_path, file_digest
from sbw_eval.errors import ConfigFileError

PROJECT_ROOT = Path(__file__).resolve().parents[2]
"""The folder above the project's packages (the checkout, or site-packages)."""

PACKAGES = ("sbw_eval", "envs", "drivers", "scenarios", "reports")
"""The project's own packages, whose sources make :func:`source_digest`."""

SOURCE_SUFFIXES = (".py", ".toml", ".json", ".xml")
"""Files of the packages that are hashed: code, configuration, data tables, networks."""

DISTRIBUTIONS = {
    "numpy": "numpy",
    "numba": "numba",
    "llvmlite": "llvmlite",
    "scipy": "scipy",
    "pandas": "pandas",
    "pyarrow": "pyarrow",
    "highway-env": "highway-env",
    "gymnasium": "gymnasium",
    "libsumo": "libsumo",
    "sumo": "eclipse-sumo",
    "stable-baselines3": "stable-baselines3",
    "torch": "torch",
}
"""Provenance key → the installed distribution whose version it records."""

MANIFEST_FORMAT = 1
"""Version of the layout of ``.sbw-batch/manifest.json``."""

NO_PROVENANCE = "none recorded (a folder begun by an sbw-eval without provenance)"
"""What a folder begun before provenance was recorded says about itself."""


# ------------------------------------------------------------------ the provenance
def source_digest(root: Path = PROJECT_ROOT, packages: Iterable[str] = PACKAGES) -> str:
    """SHA-256 over the relative path and bytes of every source file of the packages.

    Only :data:`SOURCE_SUFFIXES` files count, outside ``__pycache__`` and hidden
    folders, so compiled caches and stamps do not change it: two checkouts of
    the same commit give the same digest.
    """
    digest = hashlib.sha256()
    for package in packages:
        base = root / package
        files = [
            p
            for p in base.rglob("*")
            if p.suffix in SOURCE_SUFFIXES
            and p.is_file()
            and not any(part == "__pycache__" or part.startswith(".") for part in
                        p.relative_to(base).parts)
        ]  # fmt: skip
        for path in sorted(files):
            rel = path.relative_to(root).as_posix()
            data = path.read_bytes()
            digest.update(f"{rel}\0{len(data)}\0".encode())
            digest.update(data)
    return digest.hexdigest()


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``, else :func:`platform.processor`)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def numba_target() -> str:
    """The CPU numba compiles the loop for (``NUMBA_CPU_NAME``, else the host's)."""
    import numba
    from llvmlite import binding

    name = getattr(numba.config, "CPU_NAME", None) or binding.get_host_cpu_name()
    features = getattr(numba.config, "CPU_FEATURES", None)
    return f"{name} ({features})" if features else str(name)


def blas_libraries() -> list[dict[str, str | None]]:
    """The BLAS numpy and scipy load: ``library``, ``internal_api``, ``architecture``, ``version``.

    From :func:`threadpoolctl.threadpool_info`; ``architecture`` is the kernel
    OpenBLAS picked for this CPU (or that ``OPENBLAS_CORETYPE`` forced).  Only
    the libraries shipped with numpy and scipy are listed: others (torch's,
    libsumo's) are loaded or not depending on what ran before.
    """
    import numpy
    import scipy
    import scipy.linalg
    from threadpoolctl import threadpool_info

    scipy.linalg.get_blas_funcs("gemm")  # scipy's BLAS loaded before it is looked for
    homes = {m.__name__: Path(str(m.__file__)).resolve().parent for m in (numpy, scipy)}
    out = []
    for info in threadpool_info():
        if info.get("user_api") != "blas":
            continue
        lib = Path(str(info.get("filepath", ""))).resolve()
        for name, home in homes.items():  # numpy/… or the wheel's numpy.libs/…
            if lib.is_relative_to(home) or lib.is_relative_to(home.with_name(f"{name}.libs")):
                out.append(
                    {
                        "library": name,
                        "internal_api": info.get("internal_api"),
                        "architecture": info.get("architecture"),
                        "version": info.get("version"),
                    }
                )
    return sorted(out, key=lambda d: json.dumps(d, sort_keys=True))


@functools.cache
def current_provenance() -> dict[str, Any]:
    """The provenance of results computed by this process (a JSON object).

    Keys: ``package_version``, ``source_digest``, ``python``, the versions of
    :data:`DISTRIBUTIONS` (``None`` where not installed), ``platform``,
    ``cpu`` (model name), ``numba_cpu`` (the target of the compiled loop) and
    ``blas`` (:func:`blas_libraries`).
    """
    prov: dict[str, Any] = {
        "package_version": _version("sbw-eval") or "unknown",
        "source_digest": source_digest(),
        "python": platform.python_version(),
    }
    prov.update({key: _version(dist) for key, dist in DISTRIBUTIONS.items()})
    prov.update(
        {
            "platform": f"{platform.system()} {platform.machine()}",
            "cpu": cpu_model(),
            "numba_cpu": numba_target(),
            "blas": blas_libraries(),
        }
    )
    return prov


def provenance_id(prov: Mapping[str, Any]) -> str:
    """Short name of a provenance: the first 12 hex digits of its canonical JSON's SHA-256."""
    text = json.dumps(prov, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _show(value: Any) -> str:
    if isinstance(value, list):
        return "; ".join(
            " ".join(str(v) for v in d.values()) if isinstance(d, dict) else str(d) for d in value
        )
    return str(value)


def differences(here: Mapping[str, Any], there: Mapping[str, Any]) -> list[str]:
    """What differs between two provenances, one ``key: here 'a', folder 'b'`` per key."""
    keys = sorted(set(here) | set(there), key=lambda k: (k != "source_digest", k))
    return [
        f"{k}: here {_show(here.get(k))!r}, folder {_show(there.get(k))!r}"
        for k in keys
        if here.get(k) != there.get(k)
    ]


# ------------------------------------------------------------------ input files of a run
@functools.lru_cache(maxsize=4096)
def _sha256(path: str, size: int, mtime_ns: int) -> str:
    del size, mtime_ns  # the cache key: a changed file is hashed again
    return str(file_digest(Path(path))["sha256"])


def _name(path: Path) -> str:
    """A shipped file by its path in the project, a user's by its absolute path."""
    resolved = path.resolve()
    if resolved.is_relative_to(PROJECT_ROOT):
        return resolved.relative_to(PROJECT_ROOT).as_posix()
    return str(resolved)


@functools.lru_cache(maxsize=4096)
def _file_entry(path: str, device: int, inode: int, size: int, mtime_ns: int) -> tuple[str, str]:
    """``(name, SHA-256)`` of the file at ``path`` (:func:`_name`, :func:`_sha256`).

    Kept per path and the file its ``stat`` finds (device, inode, size [B],
    modification time [ns]): a batch reads the same few files for every run,
    and resolving each path twice cost more than the hash kept for it.  A
    changed file (size or time, as :func:`_sha256` tells) or a path that now
    leads to another file is another key.
    """
    del device, inode  # with the size and time, the cache key
    p = Path(path)
    return _name(p), _sha256(str(p.resolve()), size, mtime_ns)


def _hash_into(out: dict[str, str], path: Path) -> None:
    try:
        st = os.stat(path)
    except OSError:
        st = None
    if st is not None and not stat.S_ISDIR(st.st_mode):  # one file: its entry as kept
        try:
            name, digest = _file_entry(str(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
        except OSError as err:  # not cached: read again next time
            name, digest = _name(path), f"unreadable ({err.strerror})"
        out[name] = digest
        return
    files = sorted(p for p in path.rglob("*") if p.is_file()) if st is not None else [path]
    for p in files:
        try:
            st = p.stat()
            out[_name(p)] = _sha256(str(p.resolve()), st.st_size, st.st_mtime_ns)
        except OSError as err:
            out[_name(p)] = f"unreadable ({err.strerror})"


def _plugin_file(name: str) -> Path | None:
    """The source file of a plug-in ``package.module:Name`` outside the project (not imported)."""
    if ":" not in name:
        return None
    parts = name.split(":", 1)[0].split(".")
    if not parts[0] or parts[0] in PACKAGES:
        return None
    for entry in sys.path:
        base = Path(entry or os.getcwd()).joinpath(*parts)
        for candidate in (base.with_suffix(".py"), base / "__init__.py"):
            if candidate.is_file():
                return candidate
    return None


def run_inputs(scenario: Any) -> dict[str, str]:
    """SHA-256 of every file a run of ``scenario`` reads besides the project's sources.

    The steering-model table, the SUMO network and routes (the user's or the
    shipped default), the policy bundle of a ``policy:``/``torch:``/``learned``
    driver (every file of a bundle folder) and the module file of a plug-in
    controller or actuator.  Keys: the path in the project for shipped files,
    the absolute path for a user's.
    """
    from drivers.catalogue import policy_path
    from envs.sumo_net import DEFAULT_NET_FILE, DEFAULT_ROUTE_FILE
    from sbw_eval.stack.steering_model import DEFAULT_TABLE_PATH

    out: dict[str, str] = {}
    _hash_into(out, DEFAULT_TABLE_PATH)
    if scenario.env == "sumo":
        net = scenario.network
        for f in (
            (Path(net.net_file), Path(net.route_file))
            if net is not None
            else (DEFAULT_NET_FILE, DEFAULT_ROUTE_FILE)
        ):
            _hash_into(out, f)
    policy = policy_path(scenario.driver.name)
    if policy is not None:
        zipped = Path(f"{policy}.zip")
        _hash_into(out, policy if policy.exists() or not zipped.is_file() else zipped)
    for plugin in (scenario.controller, scenario.actuator):
        source = _plugin_file(plugin)
        if source is not None:
            _hash_into(out, source)
    return dict(sorted(out.items()))


# ------------------------------------------------------------------ sealed run records
RECORD_SEAL = "record_sha256"
"""Key of a run record holding the SHA-256 of the rest of the record."""


def _record_digest(rec: Mapping[str, Any]) -> str:
    body = {k: v for k, v in rec.items() if k != RECORD_SEAL}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def seal(rec: dict[str, Any]) -> dict[str, Any]:
    """The run record with its checksum (:data:`RECORD_SEAL`) added."""
    return {**rec, RECORD_SEAL: _record_digest(rec)}


def is_sealed(rec: Mapping[str, Any]) -> bool:
    """Whether a run record is as the batch wrote it (its checksum matches)."""
    try:
        return rec.get(RECORD_SEAL) == _record_digest(rec)
    except (TypeError, ValueError):  # not JSON-able (cannot come from a file), NaN
        return False


def record_fields(run: Any) -> dict[str, Any]:
    """What a run record says about where it comes from: ``provenance`` (id) and ``inputs``."""
    return {"provenance": provenance_id(current_provenance()), "inputs": run_inputs(run.scenario)}


# ------------------------------------------------------------------ the batch manifest
def read_manifest(out: Path) -> dict[str, Any] | None:
    """The batch manifest of a folder (``None``: there is none).

    Raises
    ------
    ConfigFileError
        The file exists but is not a manifest of this format.
    """
    path = batch_manifest_path(out)
    if not path.exists() and not path.is_symlink():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ConfigFileError(
            str(path), f"cannot be read as a batch manifest ({err}); give a new --out folder"
        ) from None
    provs = data.get("provenances") if isinstance(data, dict) else None
    if (
        not isinstance(data, dict)
        or data.get("format") != MANIFEST_FORMAT
        or not isinstance(data.get("provenance"), dict)
        or not isinstance(provs, dict)
        or not all(isinstance(v, dict) for v in provs.values())
    ):
        raise ConfigFileError(
            str(path),
            f"is not a batch manifest of format {MANIFEST_FORMAT} (an object with 'provenance' "
            "and 'provenances'); give a new --out folder",
        )
    return data


def _has_records(out: Path) -> bool:
    runs = out / "runs"
    return runs.is_dir() and any(p.suffix == ".json" for p in runs.iterdir())


def check_resume(out: Path, allow_mixed: bool) -> dict[str, Any] | None:
    """Refuse to resume a folder begun with another provenance; writes nothing.

    Parameters
    ----------
    out
        The batch folder (it may not exist yet).
    allow_mixed
        Resume a folder begun with another provenance (``--allow-mixed-provenance``).

    Returns
    -------
    dict or None
        The folder's manifest, ``None`` when it has none yet.

    Raises
    ------
    ConfigFileError
        The folder was begun with another provenance (or with none recorded,
        by an older version) and ``allow_mixed`` is false; the message names
        every key that differs.
    """
    here = current_provenance()
    manifest = read_manifest(out) if out.is_dir() else None
    if manifest is None:
        if out.is_dir() and _has_records(out) and not allow_mixed:
            raise ConfigFileError(
                str(out),
                f"its runs have no provenance ({NO_PROVENANCE}); give a new --out folder, or "
                "pass --allow-mixed-provenance to resume it anyway",
            )
        return None
    if provenance_id(here) not in manifest["provenances"] and not allow_mixed:
        diff = differences(here, manifest["provenance"])
        raise ConfigFileError(
            str(batch_manifest_path(out)),
            "the batch was begun with another provenance (" + "; ".join(diff) + "); resume it "
            "where it was begun, give a new --out folder, or pass --allow-mixed-provenance",
        )
    return manifest


def begin(out: Path, allow_mixed: bool, write: Any) -> dict[str, Any]:
    """Record this process's provenance in the batch manifest, or refuse a mixed resume.

    Parameters
    ----------
    out
        The batch folder (its lock held).
    allow_mixed
        Resume a folder begun with another provenance (``--allow-mixed-provenance``).
    write
        ``write(path, data)`` writes a JSON file atomically.

    Returns
    -------
    dict
        The manifest as written.

    Raises
    ------
    ConfigFileError
        As :func:`check_resume`; nothing is written then.
    """
    here = current_provenance()
    pid = provenance_id(here)
    manifest = check_resume(out, allow_mixed)
    if manifest is None:
        manifest = {"format": MANIFEST_FORMAT, "provenance": here, "provenances": {pid: here}}
    elif pid in manifest["provenances"]:
        return manifest
    else:
        manifest = {**manifest, "provenances": {**manifest["provenances"], pid: here}}
    write(batch_manifest_path(out), manifest)
    return manifest
