"""The main job (``sbw-eval demo``, ``make demo``): every study once, then a sweep and its report.

:func:`run_demo` checks its options and output folder before any work,
runs the studies (the passivity cases of 7.1 hands-off for 10 s, the return
test of 7.2, the road estimate on dry and wet at 35 and 80 km/h, the feel
comparison on gravel, the whole-vehicle comparison of every controller),
writes their JSON and CSV files and the figures into the folder, then runs
the sweep into ``OUT/batch`` and writes its report.

The studies draw nothing and print nothing themselves: the figures, the
report and the console are passed in as :class:`DemoHooks` by the command
line (``reports`` draws, the command line prints).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

import scenarios
from sbw_eval.errors import ParameterError
from sbw_eval.studies.return_test import ReturnTestResult
from sbw_eval.validation import in_range, output_file, positive_int

if TYPE_CHECKING:
    from sbw_eval.batch.engine import BatchSummary

DEFAULT_SWEEP = Path(scenarios.__file__).resolve().parent / "sweeps" / "default.toml"
"""The shipped sweep of the main job."""

ESTIMATE_SURFACES = ("dry", "wet")
"""Surfaces of the demo's road estimates."""

ESTIMATE_SPEEDS_KPH = (35.0, 80.0)
"""Speeds of the demo's road estimates [km/h]."""

THESIS_CASES_DURATION_S = 10.0
"""Simulated time of each passivity case [s]."""


@dataclass(frozen=True, kw_only=True)
class DemoOptions:
    """What the demo is asked to do, validated on construction.

    The fields' errors name the command line's options (``--speed-kph`` …),
    the demo's only front end.

    Attributes
    ----------
    out
        Output folder (created; a batch folder of the same sweep is resumed).
    speed_kph
        Speed of the return test [km/h], 10 … 250.
    sweep
        Sweep file run into ``out / "batch"`` with its report (named in the
        progress line as given); ``None`` skips it.
    workers
        Worker processes of the sweep, 1 … 64.
    """

    out: Path
    speed_kph: float = 80.0
    sweep: str | Path | None = DEFAULT_SWEEP
    workers: int = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        in_range("--speed-kph", self.speed_kph, 10.0, 250.0)
        if self.out.exists() and not self.out.is_dir():
            raise ParameterError("--out", f"{self.out} exists and is not a folder")
        if self.sweep is not None:
            positive_int("--workers", self.workers, 1, 64)

    @property
    def batch_dir(self) -> Path:
        """Where the sweep's batch goes."""
        return self.out / "batch"


@dataclass(frozen=True, kw_only=True)
class DemoStudies:
    """The studies' results, before anything is written.

    Attributes
    ----------
    thesis_cases
        One JSON-ready row per passivity case of 7.1 (:func:`cases_rows`).
    thesis_histories
        Their time histories (:func:`cases_histories`).
    return_test
        The return test of 7.2 at the demo's speed.
    estimates
        The road estimates, one dict per surface and speed.
    feel
        The feel comparison on gravel, per controller.
    comparison
        The whole-vehicle comparison of every controller
        (:func:`run_controller_comparison`).
    """

    thesis_cases: list[dict[str, Any]]
    thesis_histories: pd.DataFrame
    return_test: ReturnTestResult
    estimates: list[dict[str, Any]]
    feel: dict[str, Any]
    comparison: dict[str, Any]


@dataclass(frozen=True, kw_only=True)
class DemoHooks:
    """What the demo needs from the layers above the studies.

    Attributes
    ----------
    show
        Shows the studies' results (the command line prints its tables).
    say
        Shows one line of progress.
    plot_thesis_cases, plot_return_test
        Draw a figure of the histories into a PNG file and return its path.
    write_report
        Writes a batch folder's report and returns ``(report.md, report.html)``.
    """

    show: Callable[[DemoStudies], None]
    say: Callable[[str], None]
    plot_thesis_cases: Callable[[pd.DataFrame, Path], Path]
    plot_return_test: Callable[[pd.DataFrame, Path], Path]
    write_report: Callable[[Path], tuple[Path, Path]]


@dataclass(frozen=True, kw_only=True)
class DemoResult:
    """What the demo did: the studies, the files written, the batch and its report."""

    studies: DemoStudies
    files: list[Path]
    batch: BatchSummary | None = None
    """The sweep's summary; ``None`` without a sweep."""
    report: tuple[Path, Path] | None = None


def check_demo(options: DemoOptions) -> None:
    """Refuse, before any work, an output folder or a sweep the demo cannot use.

    The folder must take the studies' files; the sweep must load, its batch
    folder be new or a batch of the same sweep begun with the same code
    (:func:`check_resume`).
    """
    if options.out.is_dir():  # the studies' files can be written there
        output_file("--out", str(options.out / "thesis_cases.json"))
    if options.sweep is not None:
        from sbw_eval.batch.engine import check_output_folder
        from sbw_eval.batch.provenance import check_resume
        from scenarios.sweep import load_sweep

        check_output_folder(options.batch_dir, load_sweep(options.sweep)[1])
        check_resume(options.batch_dir, allow_mixed=False)  # another code version: refused now


def run_demo_studies(speed_kph: float) -> DemoStudies:
    """Run every study of the demo (minutes); writes nothing."""
    from sbw_eval.studies.compare_feel import run_compare_feel
    from sbw_eval.studies.controller_comparison import CONTROLLERS, run_controller_comparison
    from sbw_eval.studies.return_test import run_return_test
    from sbw_eval.studies.road_estimate import run_estimate
    from sbw_eval.studies.thesis_cases import cases_histories, cases_rows, run_thesis_cases

    cases = run_thesis_cases(duration_s=THESIS_CASES_DURATION_S)
    return_test = run_return_test(speed_kph)
    estimates = [
        run_estimate(surface, v).to_dict()
        for surface in ESTIMATE_SURFACES
        for v in ESTIMATE_SPEEDS_KPH
    ]
    return DemoStudies(
        thesis_cases=cases_rows(cases),
        thesis_histories=cases_histories(cases),
        return_test=return_test,
        estimates=estimates,
        feel=run_compare_feel("gravel", controllers=CONTROLLERS),
        comparison=run_controller_comparison(),
    )


def _write_json(path: Path, obj: Any) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    tmp.replace(path)
    return path


def write_demo_files(studies: DemoStudies, out: Path, hooks: DemoHooks) -> list[Path]:
    """Write the figures, the JSON files and the release table into ``out``; their paths."""
    from sbw_eval.studies.gamma_map import gamma_sensitivity

    files = [
        hooks.plot_thesis_cases(studies.thesis_histories, out / "thesis_cases.png"),
        hooks.plot_return_test(studies.return_test.histories, out / "return_test.png"),
    ]
    for name, obj in (
        ("thesis_cases.json", studies.thesis_cases),
        ("return_test.json", studies.return_test.to_dict()),
        ("estimate.json", studies.estimates),
        ("compare_feel.json", studies.feel),
        ("controllers.json", studies.comparison),
        ("gamma_sensitivity.json", gamma_sensitivity()),  # docs/gamma-bounds.md
    ):
        files.append(_write_json(out / name, obj))
    studies.return_test.releases.to_csv(out / "return_test_releases.csv", index=False)
    files.append(out / "return_test_releases.csv")
    return files


def run_demo(options: DemoOptions, hooks: DemoHooks) -> DemoResult:
    """The main job: check, run the studies, write their files, run the sweep and report it.

    Raises
    ------
    ParameterError, ConfigFileError
        A folder or sweep the demo cannot use, before any work is done.
    """
    check_demo(options)
    studies = run_demo_studies(options.speed_kph)
    options.out.mkdir(parents=True, exist_ok=True)
    hooks.show(studies)
    files = write_demo_files(studies, options.out, hooks)
    hooks.say("written: " + ", ".join(str(f) for f in files))
    if options.sweep is None:
        return DemoResult(studies=studies, files=files)
    from sbw_eval.batch.engine import run_batch

    summary = run_batch(options.sweep, options.batch_dir, workers=options.workers, progress=True)
    md, html = hooks.write_report(options.batch_dir)
    hooks.say(
        f"sweep {options.sweep}: {summary.total} runs ({summary.ran} ran, {summary.skipped} "
        f"resumed, {summary.failed} failed); report: {md}, {html}"
    )
    return DemoResult(studies=studies, files=files, batch=summary, report=(md, html))
