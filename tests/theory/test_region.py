"""The admissible region Q(t): the run and the desired path lie in it; admissible() keeps only members."""

import numpy as np

from casmm.theory.region import admissible
from tests.helpers import SEED


def test_region_contains_the_run_and_the_desired_path(paper_run):
    sc, g, run, region = paper_run
    assert region.inside(run.q.T, run.t).all()
    lo, hi = region.theta2_range
    assert lo <= run.q[:, 4].min() and run.q[:, 4].max() <= hi


def test_admissible_configurations_are_on_the_fiber_and_in_the_region(paper_run, paper_model):
    sc, g, run, region = paper_run
    em, gv, p, _ = paper_model
    rng = np.random.default_rng(SEED)
    t = rng.uniform(0, 12, 200)
    z = 0.05 * rng.standard_normal((9, 200))
    q, ok = admissible(em, region, t, z, gv, p, rng)
    assert 0 < ok.sum() < 200                 # some tip positions have no configuration in the tube
    res = np.asarray(em.fiber.map(200)(q, t[None, :], z, gv, p)[0])
    # Newton's residual criterion of admissible(), 1e-9 m
    assert np.linalg.norm(res[:, ok], axis=0).max() < 1e-9
    assert region.inside(q[:, ok], t[ok]).all()
