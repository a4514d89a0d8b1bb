"""The SX graphs the proved constants are evaluated on, one :class:`RegionFunctions` per scenario.

From the :class:`~casmm.theory.error_model.ErrorModel`'s own ``parts`` graph (M_ST, N_d, dNtil/dz
at 0 and the Hessians of Ntil in z) as Functions of ``x = [t, theta, theta_1, theta_2]``, their exact
Jacobians, ball / affine evaluators, the inverse-free pencil of M_ST's eigenvalues
(:func:`_pencil_expr`) and the model's JJ' and Cauchy-Binet determinant behind the
verified-inverse hints (:mod:`casmm.theory.rigorous.inverse`). The branch-and-bound that uses them
is :mod:`casmm.theory.rigorous.constants`.
"""

from __future__ import annotations

import casadi as ca

from casmm.errors import ConfigError
from casmm.model import model_functions, reduced_functions
from casmm.scenario import Scenario, true_plant
from casmm.store import digest
from casmm.theory.error_model import error_model
from casmm.theory.rigorous.affine import AffineFunction
from casmm.theory.rigorous.intervals import IntervalFunction
from casmm.theory.rigorous.inverse import (
    HintedAffineFunction,
    InverseHints,
    hinted_function,
)

__all__ = ["HINTED", "RegionFunctions", "expression_digest", "region_functions"]

#: Outputs evaluated with the verified-inverse hints (their graphs go through J^+ = J'(JJ')^-1).
HINTED = ("M", "Nd", "L", "H")


class RegionFunctions:
    """SX Functions of ``x = [t, theta, theta_1, theta_2]`` (x = y = 0, z = 0) for one scenario, from the
    :class:`~casmm.theory.error_model.ErrorModel`'s own ``parts`` graph, with their ball evaluators and
    exact Jacobians: ``M`` (M_ST, 9), ``Nd`` (N_d, 3), ``L`` (dNtil/dz at 0, 27), ``H`` (the three
    Hessians of Ntil in z, 243)."""

    def __init__(self, scenario: Scenario):
        em = error_model(scenario)
        s = em._sym
        outs = em.parts(s["t"], s["z"], s["q"], s["g"], s["p"], s["scales"])
        Ntil, N_d, M = outs[0], outs[1], outs[2]
        z, q = s["z"], s["q"]
        for name, e in (("Ntil", Ntil), ("N_d", N_d), ("M_ST", M)):
            if ca.depends_on(e, q[0]) or ca.depends_on(e, q[1]):
                raise ConfigError(f"rigorous bounds: {name} depends on the platform position; the relaxation "
                                  "that drops the fiber constraint does not apply")
        H = [ca.hessian(Ntil[k], z)[0] for k in range(3)]
        if any(ca.depends_on(h, z) for h in H):
            raise ConfigError("rigorous bounds: Ntil is not quadratic in z; the bound rho <= A + s B/2 does not apply")
        if ca.depends_on(N_d, z) or ca.depends_on(M, z):
            raise ConfigError("rigorous bounds: N_d or M_ST depends on z")
        x = ca.SX.sym("x", 4)
        qq = ca.vertcat(0, 0, x[1], x[2], x[3])

        def sub(e):
            return ca.substitute(ca.substitute(ca.substitute(e, q, qq), s["t"], x[0]), z, ca.DM.zeros(z.numel()))

        exprs = {"M": ca.vec(M), "Nd": N_d, "L": ca.vec(ca.jacobian(Ntil, z)),
                 "H": ca.vertcat(*[ca.vec(h) for h in H])}
        exprs["pencil_lo"], exprs["pencil_hi"] = _pencil_expr(scenario, x, s["p"], s["scales"])
        ins = [x, s["g"], s["p"], s["scales"]]
        self.fn, self.jac, self.ival, self.ijac, self.aff = {}, {}, {}, {}, {}
        self._ins, self._expr = ins, {}
        for name, e in exprs.items():
            e = sub(e)
            self._expr[name] = e
            self.fn[name] = ca.Function(f"proved_{name}", ins, [e], ["x", "g", "p", "scales"], [name], {"cse": True})
            self.jac[name] = ca.Function(f"proved_{name}_jac", ins, [ca.densify(ca.jacobian(e, x))],
                                         ["x", "g", "p", "scales"], ["jac"], {"cse": True})
        # the inverse inside J^+ = J'(JJ')^-1, from the model's own Functions at the plant's p_true(t): W names the
        # graph's nodes (inverse.inverse_nodes), A = JJ' and Cauchy-Binet's det(JJ') = sum_i det(J_i)^2 enclose them
        mf = model_functions()
        pt, _ = true_plant(s["t"], s["p"], s["scales"])
        A, J = mf.JJt(q, pt), mf.J_jt(q, pt)
        self._W = sub(ca.vec(ca.inv_minor(A)))
        cb = sub(sum(ca.det(J[:, [c for c in range(4) if c != i]]) ** 2 for i in range(4)))
        self.aux = {"JJt": ca.Function("proved_JJt", ins, [sub(ca.vec(A))], ["x", "g", "p", "scales"], ["JJt"],
                                       {"cse": True}),
                    "det_JJt": ca.Function("proved_det_JJt", ins, [cb], ["x", "g", "p", "scales"], ["det"],
                                           {"cse": True}),
                    # d det / d theta (the heading): zero in exact arithmetic, its enclosure is the mean-value remainder
                    "det_JJt_dtheta": ca.Function("proved_det_JJt_dtheta", ins, [ca.jacobian(cb, x[1])],
                                                  ["x", "g", "p", "scales"], ["ddet"], {"cse": True})}
        self.nodes, self._hints = {}, None
        self.scenario = scenario

    def inverse_nodes(self, name: str) -> tuple:
        """``(f, jac, nodes_f, nodes_jac)``: the Function of output ``name`` and its Jacobian, each with
        ``vec(W)`` as a second output (no work-vector reuse), and their
        :class:`~casmm.theory.rigorous.inverse.InverseNodes` (None where the graph has no W node)."""
        if name not in self.nodes:
            e = self._expr[name]
            x = self._ins[0]
            names = ["x", "g", "p", "scales"]
            f, nf = hinted_function(f"proved_{name}_hinted", self._ins, e, self._W, names)
            j, nj = hinted_function(f"proved_{name}_jac_hinted", self._ins, ca.densify(ca.jacobian(e, x)), self._W,
                                    names)
            self.nodes[name] = (f, j, nf if nf is not None and nf.merged else None,
                                nj if nj is not None and nj.merged else None)
        return self.nodes[name]

    def hinted(self, name: str) -> bool:
        """Whether output ``name`` is evaluated with the verified-inverse hints (:data:`HINTED`)."""
        return name in HINTED and self.inverse_nodes(name)[2] is not None

    def box_hints(self, xb, fixed, max_boxes: int = 1, scale=None) -> dict:
        """The hints of the box ``xb`` (:class:`~casmm.theory.rigorous.inverse.InverseHints`; ``max_boxes``
        sub-boxes where the box's own verified inverse fails)."""
        if self._hints is None:
            self._hints = InverseHints(self.aux["JJt"], self.aux["det_JJt"], self.aux["det_JJt_dtheta"], dim=1)
        return self._hints(xb, fixed, max_boxes, scale)

    def interval(self, name: str) -> tuple[IntervalFunction, IntervalFunction]:
        """Ball evaluators of output ``name`` and of its Jacobian (output 0; with hint nodes where
        :meth:`hinted`: the determinant and W nodes accept the box's :meth:`box_hints`)."""
        if name not in self.ival:
            if self.hinted(name):
                f, j, nf, nj = self.inverse_nodes(name)
                self.ival[name] = IntervalFunction(f, nf.hint_nodes())
                self.ijac[name] = IntervalFunction(j, nj.hint_nodes() if nj is not None else None)
            else:
                self.ival[name] = IntervalFunction(self.fn[name])
                self.ijac[name] = IntervalFunction(self.jac[name])
        return self.ival[name], self.ijac[name]

    def affine(self, name: str):
        """The :class:`~casmm.theory.rigorous.affine.AffineFunction` of output ``name`` (output 0; a
        :class:`~casmm.theory.rigorous.inverse.HintedAffineFunction` where :meth:`hinted`)."""
        if name not in self.aff:
            if self.hinted(name):
                f, _, nf, _ = self.inverse_nodes(name)
                self.aff[name] = HintedAffineFunction(f, nf.hint_nodes())
            else:
                self.aff[name] = AffineFunction(self.fn[name])
        return self.aff[name]

    def digest(self) -> str:
        """sha256 of the serialized Functions: the hash of the expressions a certificate is proved on
        (the constants' graphs and the hints' JJ' and Cauchy-Binet determinant)."""
        fns = dict(self.fn, **{f"aux:{k}": v for k, v in self.aux.items()})
        return digest(*[fns[k].serialize() for k in sorted(fns)])


def _pencil_expr(scenario: Scenario, x, p, scales):
    """``([vec M_j; vec J'SJ], vec kk')`` (16 + 16, 16): inverse-free bounds of the eigenvalues of M_ST.

    With ``J = J_jt``, ``J^+ = J'(JJ')^-1`` (8), ``M_T = J^+' M_j J^+`` (9) and ``M_ST = T' M_T T`` (14):
    for ``v`` in R^3 put ``n = J^+ T v`` (a joint velocity); then ``v' M_ST v = n' M_j n`` and
    ``J n = T v``, so ``|v|^2 = n' J' S J n`` with ``S = T^-T T^-1``. Hence ``M_j - mu J'SJ >= 0``
    implies ``lambda_min(M_ST) >= mu``. And n is orthogonal to null(J) = span(k), so
    ``nu M_j <= J'SJ + s kk'`` (any s >= 0) implies ``lambda_max(M_ST) <= 1/nu`` (docs/theory.md,
    section 10). Every entry is polynomial / trigonometric in q (no ``(JJ')^-1``; ``T^-1`` is the
    model's unit-triangular T inverted by minors), from the model's own Functions M_j, J_jt, T at the
    plant's ``p_true(t)``.
    """
    mf, red = model_functions(), reduced_functions(scenario.surface)
    qq = ca.vertcat(0, 0, x[1], x[2], x[3])
    pt, _ = true_plant(x[0], p, scales)
    J, T = mf.J_jt(qq, pt), red.T(qq, pt)
    Ti = ca.inv_minor(T)
    Mj = mf.M_j(qq, pt)
    # k spans null(J): its entries are the signed 3x3 minors of J (J k = 0 by Laplace expansion), so
    # k k' is polynomial too and, like M_j and J'J, invariant under the heading rotation J -> R J
    k = ca.vertcat(*[(-1) ** i * ca.det(J[:, [c for c in range(4) if c != i]]) for i in range(4)])
    flat = lambda *ms: ca.vertcat(*[ca.vec(ca.densify(m)) for m in ms])
    return flat(Mj, J.T @ Ti.T @ Ti @ J), flat(k @ k.T)


_CACHE: dict = {}


def region_functions(scenario: Scenario) -> RegionFunctions:
    """The cached :class:`RegionFunctions` of ``scenario``'s trajectory and surface (scales are inputs)."""
    key = (scenario.trajectory, scenario.surface)
    if key not in _CACHE:
        _CACHE[key] = RegionFunctions(scenario)
    return _CACHE[key]


def expression_digest(scenario: Scenario) -> str:
    """Digest of the Functions the proved constants are evaluated on (see :meth:`RegionFunctions.digest`)."""
    return region_functions(scenario).digest()
