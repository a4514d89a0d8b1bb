"""Table 6 metric definitions on synthetic signals with known answers."""

import numpy as np
import pytest

from casmm.loop import METRIC_KEYS, OUTPUTS, PAPER_TABLE6, SimResult, compute_metrics


def _result(N=1000, dt=1e-3):
    t = np.arange(N) * dt
    data = {name: (np.zeros(N) if size == 1 else np.zeros((N, size))) for name, size in OUTPUTS}
    data["t"] = t
    return SimResult(data=data, x=np.zeros((N, 3)), dt=dt, wall_s=0.5)


def test_rmse_per_world_axis_and_force():
    res = _result()
    res.data["X_d"][:, 2] = 0.3          # X_T order (y, z, x): error 0.3 along X^w only
    res.data["X_d"][:, 1] = np.where(np.arange(1000) < 500, 0.2, 0.0)  # half the samples 0.2 along Z^w
    res.data["lambda_d"][:] = 0.1
    m = compute_metrics(res)
    assert m["rmse_x"] == pytest.approx(0.3) and m["rmse_y"] == 0.0
    assert m["rmse_z"] == pytest.approx(np.sqrt(0.5 * 0.04))
    assert m["rmse_f"] == pytest.approx(0.1)


def test_total_variation_and_energy():
    res = _result()
    res.data["tau"][:, 0] = np.where(np.arange(1000) % 2 == 0, 1.0, -1.0)  # 999 jumps of 2
    res.data["tau"][:, 3] = 2.0
    res.data["nu"][:, 3] = -3.0                                           # |tau nu| = 6 W for 1 s
    m = compute_metrics(res)
    assert m["tv_tauL"] == pytest.approx(2 * 999) and m["tv_tau2"] == 0.0
    assert m["tec"] == pytest.approx(6.0 * 1000 * 1e-3 + 1.0 * 0.0)  # tau_L has nu_L = 0


def test_contact_metrics_and_onset():
    res = _result()
    c = (np.arange(1000) >= 300) & (np.arange(1000) < 700)
    res.data["contact"][:] = c.astype(float)
    res.data["lambda_d"][c] = 0.5
    res.data["lambda_h"][c] = 0.49
    res.data["Theta"][:] = np.where(c, 1e-12, 0.1)
    res.data["Theta"][100] = -0.004        # 4 mm penetration while free
    res.data["gap_before"][300] = 0.0055
    m = compute_metrics(res)
    assert m["max_force_err"] == pytest.approx(0.01)
    assert m["max_theta_contact"] == pytest.approx(1e-12)
    assert m["max_penetration_free"] == pytest.approx(0.004)
    assert m["contact_start"] == pytest.approx(0.3) and m["onset_gap"] == pytest.approx(0.0055)
    assert m["n_contact_switches"] == 2


def test_metric_keys_and_paper_table_complete():
    m = compute_metrics(_result())
    assert set(METRIC_KEYS) <= set(m)
    for key in [("robust", 1), ("robust", 2), ("model-based", 1), ("model-based", 2)]:
        assert set(PAPER_TABLE6[key]) == {"rmse_x", "rmse_y", "rmse_z", "rmse_f", "tv_tauL", "tv_tauR",
                                          "tv_tau1", "tv_tau2", "tec"}
    assert PAPER_TABLE6[("robust", 1)]["tv_tau2"] == 16.16   # transcribed from Table 6


def test_thetadot_alias():
    res = _result()
    assert res.thetadot_j is res.nu
