"""``autopilot.kalman``: filterpy's filters without ``scipy.stats`` at import, answers unchanged.

Each check runs in a fresh interpreter (this one may have imported filterpy the usual way).
"""

from __future__ import annotations

import subprocess
import sys


def _run(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    return done.stdout.strip()


def test_the_vehicle_process_starts_without_scipy_stats() -> None:
    assert _run("import sys, autopilot.__main__; print('scipy.stats' in sys.modules)") == "False"


def test_filterpy_stats_answers_as_filterpys_own_once_used() -> None:
    out = _run("""
import numpy as np
from autopilot.kalman import ExtendedKalmanFilter
import filterpy.stats
from filterpy.stats import logpdf, norm_cdf
from scipy.stats import multivariate_normal, norm
x, mean, cov = np.array([0.3, -1.0]), np.array([0.1, 0.2]), np.array([[2.0, 0.3], [0.3, 1.0]])
assert logpdf(x, mean, cov) == multivariate_normal.logpdf(x, mean, cov)
assert norm_cdf((-1.0, 1.0), 0.0, 1.0) == norm.cdf(1.0) - norm.cdf(-1.0)
ekf = ExtendedKalmanFilter(dim_x=2, dim_z=1)
ekf.x, ekf.P, ekf.R = np.array([[1.0], [0.0]]), np.eye(2), np.array([[0.5]])
H = np.array([[1.0, 0.0]])
ekf.update(np.array([[1.4]]), lambda x: H, lambda x: H @ x)
S = H @ (np.eye(2)) @ H.T + 0.5
assert np.isclose(ekf.log_likelihood, multivariate_normal.logpdf([0.4], [0.0], S))
print(type(filterpy.stats).__name__)
""")
    assert out == "_LazyStats"
