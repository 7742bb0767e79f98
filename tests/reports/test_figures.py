import numpy as np
import pandas as pd

from reports.figures import plot_fit, plot_return_test, plot_thesis_cases


def test_figures_are_nonempty_png(tmp_path):
    t = np.linspace(0, 1, 50)
    hist = pd.DataFrame({"case": "7.1", "time_s": t, "angle_deg": np.cos(t), "stored_energy_j": t})
    ret = pd.DataFrame({"model": "target", "release_deg": 60.0, "time_s": t, "angle_deg": t})
    pts = pd.DataFrame(
        {"test": "transition", "speed_kph": 80.0, "angle_deg": t, "torque_nm": t, "fitted_nm": t}
    )
    for fn, df, name in (
        (plot_thesis_cases, hist, "a.png"),
        (plot_return_test, ret, "b.png"),
        (plot_fit, pts, "c.png"),
    ):
        p = fn(df, tmp_path / name)
        assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 5000
    assert not list(tmp_path.glob("*.tmp*"))
