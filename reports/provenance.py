"""The provenance of a batch folder as the report shows it: where its results come from.

Reads ``.sbw-batch/manifest.json`` (written by :mod:`sbw_eval.batch.provenance`)
and the provenance named by each run record ``runs/<run_id>.json``; computes
nothing.  A folder of one provenance gets one short table; a folder resumed
with ``--allow-mixed-provenance`` gets one column per provenance and the runs
of each.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from sbw_eval.batch.layout import batch_manifest_path

SHOWN_KEYS = (
    "package_version", "source_digest", "python", "numpy", "numba", "llvmlite", "scipy",
    "pandas", "pyarrow", "highway-env", "gymnasium", "libsumo", "sumo", "stable-baselines3",
    "torch", "platform", "cpu", "numba_cpu", "blas",
)  # fmt: skip
"""Provenance keys in the order the report lists them."""


@dataclass(frozen=True, kw_only=True)
class BatchProvenance:
    """The provenances of a batch folder.

    Attributes
    ----------
    provenances
        ``{id: provenance}``, the one the batch was begun with first.
    runs
        ``{id: [run_id, …]}``: the runs whose record names each provenance
        (``"unknown"``: records that name none).
    note
        Why there is nothing to show (no manifest, unreadable), else ``""``.
    """

    provenances: dict[str, dict[str, Any]]
    runs: dict[str, list[str]]
    note: str = ""


def _value(value: Any) -> str:
    if isinstance(value, list):  # the BLAS libraries
        return "; ".join(
            " ".join(str(v) for v in d.values() if v is not None) if isinstance(d, dict) else str(d)
            for d in value
        )
    if value is None:
        return "not installed"
    return str(value)


def read_batch_provenance(root: Path) -> BatchProvenance:
    """The provenances of the batch folder ``root`` and which runs came from each."""
    path = batch_manifest_path(root)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return BatchProvenance(
            provenances={}, runs={}, note=f"no provenance recorded ({path.name} is missing)"
        )
    except (OSError, ValueError) as err:
        return BatchProvenance(provenances={}, runs={}, note=f"{path} unreadable: {err}")
    provs = data.get("provenances") if isinstance(data, dict) else None
    if not isinstance(provs, dict) or not all(isinstance(v, dict) for v in provs.values()):
        return BatchProvenance(provenances={}, runs={}, note=f"{path} is not a batch manifest")
    runs: dict[str, list[str]] = {}
    for rec_path in sorted((root / "runs").glob("*.json")):
        try:
            rec = json.loads(rec_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(rec, dict):
            pid = rec.get("provenance")
            runs.setdefault(pid if isinstance(pid, str) else "unknown", []).append(rec_path.stem)
    return BatchProvenance(provenances=dict(provs), runs=runs)


def provenance_table(prov: BatchProvenance) -> pd.DataFrame:
    """One row per provenance key, one column per provenance (its id and run count)."""
    columns: dict[str, list[str]] = {"": list(SHOWN_KEYS)}
    for pid, p in prov.provenances.items():
        n = len(prov.runs.get(pid, []))
        columns[f"{pid} ({n} run{'' if n == 1 else 's'})"] = [_value(p.get(k)) for k in SHOWN_KEYS]
    df = pd.DataFrame(columns)
    if len(prov.provenances) > 1:  # mark the keys that differ
        values = df.iloc[:, 1:]
        differs = values.nunique(axis=1) > 1
        df[""] = [f"{k} (differs)" if d else k for k, d in zip(df[""], differs, strict=True)]
    return df


def provenance_line(pid: str, p: dict[str, Any]) -> str:
    """One provenance as one line of text: ``key value, …`` in :data:`SHOWN_KEYS` order."""
    return f"{pid}: " + ", ".join(f"{k} {_value(p.get(k))}" for k in SHOWN_KEYS)


def runs_by_provenance(prov: BatchProvenance) -> list[str]:
    """``id: run, run, …`` per provenance, for a folder of more than one."""
    return [f"{pid}: {', '.join(ids)}" for pid, ids in prov.runs.items()]
