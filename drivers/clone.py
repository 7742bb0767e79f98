"""Behaviour cloning: fit a driver model to recorded (observation, action) pairs.

:func:`fit_bc` fits a small MLP (observation → normalised hand-wheel torque)
to pairs and saves it as a policy bundle (:mod:`drivers.bundle`,
``algorithm = "BC"``) that ``policy:BUNDLE`` plays.  The pairs of a batch
folder come from :mod:`sbw_eval.studies.clone`, which replays its runs;
``sbw-eval train --algo bc --from BATCH_DIR --out BUNDLE`` does both.

The model: inputs standardised by the pairs' mean and standard deviation
(clipped at ±10; saved as the bundle's statistics, ``normalisation =
"standardise"``), two hidden layers of 64 ``tanh`` units, a ``tanh`` output
in [-1, 1]; fitted by mean-squared error with Adam (mini-batches of 256,
seeded).  The bundle holds the weights and statistics as data
(:mod:`drivers.bundle`), the same computation the fit used: no TorchScript
program is written.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers.bundle import (
    ObsNormaliser,
    check_out_folder,
    library_versions,
    load_policy,
    write_bundle,
)
from drivers.bundle_import import network_from_modules
from sbw_eval.errors import ParameterError
from sbw_eval.validation import in_range, positive_int

HIDDEN = 64
"""Width of the two hidden layers."""

CLIP = 10.0
"""Clip of the standardised inputs [-]."""


def bc_options(
    *, out: str | Path, seed: int, epochs: int, learning_rate: float, eval_duration_s: float
) -> tuple[Path, int, int, float, float]:
    """Validated options of :func:`fit_bc`: ``(out, seed, epochs, learning_rate, eval_s)``.

    Raises
    ------
    ParameterError
        A value outside its range, or ``out`` is a file or a folder that is
        not empty.
    """
    seed_ = positive_int("seed", seed, 0, 2**32 - 1)
    n_epochs = positive_int("epochs", epochs, 1, 100_000)
    lr = in_range("learning_rate", learning_rate, 0.0, 1.0, low_open=True)
    eval_s = in_range("eval_duration_s", eval_duration_s, 0.1, 3600.0)
    target = check_out_folder(out)
    return target, seed_, n_epochs, lr, eval_s


def _module(n_in: int, seed: int) -> Any:
    """The MLP on standardised inputs (what the bundle's card declares)."""
    import torch

    torch.manual_seed(seed)
    return torch.nn.Sequential(
        torch.nn.Linear(n_in, HIDDEN), torch.nn.Tanh(),
        torch.nn.Linear(HIDDEN, HIDDEN), torch.nn.Tanh(),
        torch.nn.Linear(HIDDEN, 1), torch.nn.Tanh(),
    )  # fmt: skip


def fit_bc(
    x: np.ndarray,
    y: np.ndarray,
    *,
    out: str | Path,
    source: dict[str, Any],
    seed: int = 0,
    epochs: int = 200,
    learning_rate: float = 1e-3,
    eval_duration_s: float = 60.0,
    progress: bool = True,
    command: str | None = None,
) -> Path:
    """Fit a behaviour-cloning driver to (observation, action) pairs and save it as a bundle.

    Parameters
    ----------
    x, y
        ``(n, 11)`` observations (float32) and ``(n,)`` normalised actions in [-1, 1].
    out
        Bundle folder to write.
    source
        Where the pairs came from, recorded as the card's ``env_kwargs``
        (e.g. the batch folder and its run ids).
    seed
        Seed of the initial weights and the mini-batch order.
    epochs
        Passes over the pairs [-], 1 … 100000.
    learning_rate
        Adam step size, in (0, 1].
    eval_duration_s
        Length of each evaluation episode (80 km/h, dry, wet, snow) [s].
    progress
        Print progress on stderr.
    command
        Training command to record in the card.

    Returns
    -------
    Path
        The bundle folder.
    """
    target, seed_, n_epochs, lr, eval_s = bc_options(
        out=out, seed=seed, epochs=epochs, learning_rate=learning_rate,
        eval_duration_s=eval_duration_s,
    )  # fmt: skip
    if x.ndim != 2 or len(x) != len(y) or len(y) == 0:
        raise ParameterError("x", f"needs (n, k) observations for n > 0 actions; got {x.shape}")
    import torch

    t0, cpu0 = time.perf_counter(), time.process_time()
    mean = x.mean(axis=0).astype(np.float64)
    std = np.maximum(x.std(axis=0), 1e-6).astype(np.float64)
    normaliser = ObsNormaliser(mean, std**2, 0.0, CLIP)
    module = _module(x.shape[1], seed_)
    xt = torch.from_numpy(normaliser(x))
    yt = torch.from_numpy(y.astype(np.float32)).reshape(-1, 1)
    opt = torch.optim.Adam(module.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed_)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    loss_value = math.nan
    try:
        for epoch in range(n_epochs):
            order = torch.randperm(len(xt), generator=gen)
            total = 0.0
            for start in range(0, len(xt), 256):
                idx = order[start : start + 256]
                loss = torch.mean((module(xt[idx]) - yt[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += loss.item() * len(idx)
            loss_value = total / len(xt)
            if progress and (epoch + 1) % max(1, n_epochs // 10) == 0:
                print(f"bc: epoch {epoch + 1}/{n_epochs}, mse {loss_value:.3g}",
                      file=sys.stderr, flush=True)  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    module.eval()
    from drivers.train import EVAL_SURFACES, evaluate

    network = network_from_modules(list(module), "the behaviour-cloning fit")
    with tempfile.TemporaryDirectory(prefix=".sbw-bc-") as tmp:
        base = {"algorithm": "BC", "normalisation": "standardise", "env_id": "sbw/Road-v0"}
        staged = write_bundle(Path(tmp) / "staged", base, network, normaliser)
        played = load_policy(staged)
        final = [evaluate(played.predict, s, duration_s=eval_s) for s in EVAL_SURFACES]
        card = {
            **base,
            "env_kwargs": source,
            "max_torque_nm": 8.0,
            "training_command": command or "sbw-eval train --algo bc",
            "seed": seed_,
            "timesteps": len(y),
            "hyperparameters": {
                "hidden": [HIDDEN, HIDDEN],
                "activation": "tanh",
                "epochs": n_epochs,
                "learning_rate": lr,
                "batch_size": 256,
                "loss": "mse",
            },
            "training_mse": loss_value,
            "training_wall_s": round(time.perf_counter() - t0, 1),
            "training_cpu_s": round(time.process_time() - cpu0, 1),
            "evaluation": {"final": final},
            "library_versions": library_versions(),
        }
        return write_bundle(target, card, network, normaliser)
