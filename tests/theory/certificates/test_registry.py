"""The certificate registry: names and order, one certify(inputs) contract, dispatch equal to the direct call."""

import numpy as np
import pytest

from casmm.control.gains import Gains
from casmm.errors import ConfigError
from casmm.theory import (CERTIFICATES, CertificateInputs, CertificateMethod, certificate_analytic, certificate_sdp,
                          run_certificate)
from tests.theory.toys import DoubleIntegrator

TOY = DoubleIntegrator(m=1.0, D=0.5)
TOY_GAINS = Gains(k=(200, 200, 200), alpha1=(1, 1, 1), alpha2=(2, 2, 2), K_lambda=(1,))


def _toy_inputs():
    return CertificateInputs(gains=TOY_GAINS, curves=TOY.curves(TOY_GAINS), z0=TOY.z0(TOY_GAINS),
                             V0=TOY.V0(TOY_GAINS), M0=TOY.m * np.eye(3))


def test_names_and_order_are_the_cli_and_study_columns():
    assert list(CERTIFICATES) == ["analytic", "sdp", "linear-exact"]
    for name, method in CERTIFICATES.items():
        assert isinstance(method, CertificateMethod) and method.name == name
    assert [m.claims_decrease for m in CERTIFICATES.values()] == [True, True, False]


@pytest.mark.parametrize("name", ["analytic", "sdp"])
def test_dispatch_is_the_direct_call(name):
    inp = _toy_inputs()
    via = run_certificate(name, inp.gains, None, None, inp.curves, inp.z0, inp.V0, inp.M0)
    direct = (certificate_analytic(inp.gains, inp.curves, inp.z0, inp.V0) if name == "analytic"
              else certificate_sdp(inp.gains, inp.curves, inp.z0, inp.M0))
    again = CERTIFICATES[name].certify(inp)
    for c in (via, again):
        assert c.to_dict() == direct.to_dict()
        assert (c.P is None and direct.P is None) or np.array_equal(c.P, direct.P)
        assert {k: v for k, v in c.info.items() if k != "wall_s"} == {k: v for k, v in direct.info.items()
                                                                       if k != "wall_s"}


def test_unknown_names_and_options_are_refused():
    inp = _toy_inputs()
    with pytest.raises(ConfigError, match="expected one of"):
        run_certificate("lmi", inp.gains, None, None, inp.curves, inp.z0, inp.V0, inp.M0)
    with pytest.raises(ConfigError, match="takes no options"):
        CERTIFICATES["analytic"].certify(inp, n_t=3)
    with pytest.raises(TypeError):
        CERTIFICATES["sdp"].certify(inp, n_t=3)
