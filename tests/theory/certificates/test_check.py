"""The sampled decrease check: passes for valid certificates, fails for a false claim, refuses the funnel."""

from dataclasses import replace

import pytest

from casmm.control.gains import Gains
from casmm.errors import ConfigError
from casmm.theory import Certificate, decrease_check
from tests.helpers import SEED
from tests.theory.toys import DoubleIntegrator

TOY = DoubleIntegrator(m=1.0, D=0.5)
#: alpha = (1, 1, 1), (2, 2, 2): toy rho = ||(1, -6, 3)|| = sqrt(46); k >= 2 * 46 / 0.5 = 184
TOY_GAINS = Gains(k=(200, 200, 200), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(1,))


@pytest.mark.parametrize("name", ["analytic", "sdp"])
def test_valid_certificate_passes_a_sampled_decrease_check(name):
    cert = TOY.certify(TOY_GAINS, name)
    assert cert.valid
    chk = decrease_check(cert, TOY_GAINS, TOY.system(TOY_GAINS), n=4000, seed=SEED)
    assert chk["n_checked"] > 1000 and chk["violations"] == 0


def test_decrease_check_can_fail():
    cert = TOY.certify(TOY_GAINS, "analytic")
    fake = replace(cert, decay=cert.decay * 1e3)          # claims a decay the system does not have
    chk = decrease_check(fake, TOY_GAINS, TOY.system(TOY_GAINS), n=2000, seed=SEED)
    assert chk["violations"] > 0


def test_decrease_check_refuses_a_certificate_without_a_decrease_condition():
    funnel = Certificate.invalid("linear-exact", "not run")
    with pytest.raises(ConfigError, match="analytic or sdp"):
        decrease_check(funnel, TOY_GAINS, TOY.system(TOY_GAINS))
    invalid = TOY.certify(replace(TOY_GAINS, k=(5.0, 5.0, 5.0)), "analytic")
    assert not invalid.valid
    with pytest.raises(ConfigError, match="no bounded domain"):
        decrease_check(invalid, TOY_GAINS, TOY.system(TOY_GAINS))


@pytest.mark.parametrize("method, valid", [("optimized", False), ("sampled", False), ("rigorous", True)])
def test_reports_call_valid_only_what_is_proved(method, valid):
    """Issue 15: a report's "valid" is proved; the conditions holding on estimated constants is "valid_on_estimates"."""
    cert = Certificate("analytic", True, 0.1, 0.5, 0.2, True, method=method)
    d = cert.to_dict()
    assert (d["valid"], d["valid_on_estimates"], d["rigorous"]) == (valid, True, valid) and cert.proved is valid
    failed = Certificate.invalid("analytic", "sigma <= 0", method="rigorous").to_dict()
    assert (failed["valid"], failed["valid_on_estimates"]) == (False, False)
