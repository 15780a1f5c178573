"""Start-up (issue 30): the NMPC's cold-start solvers use the compiled functions of its main
solvers and keep their own QP hot starts; the compiled-library cache's key (codegen.cache_key,
a hash of the function's serialization) changes whenever the generated C could change.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from biped_cosim.components.controller import codegen
from biped_cosim.components.controller.nmpc import Nmpc
from biped_cosim.components.controller.ocp import SINGLE_SUPPORT, PhaseOcp
from biped_cosim.components.controller.settings import NmpcSettings
from biped_cosim.components.controller.solver import RealTimeIteration, SqpMethod

from test_nmpc_ocp import MID_STANCE, MID_STANCE_RATE, flat_parameters


@pytest.fixture(scope="module")
def ssp():
    return PhaseOcp(NmpcSettings(), SINGLE_SUPPORT)


def test_the_cold_sqp_solvers_share_the_main_solvers_functions_not_their_solvers():
    nmpc = Nmpc()
    assert nmpc.settings.solver == "sqp" and nmpc.settings.jit
    for phase, main in nmpc.solvers.items():
        cold = nmpc.cold_solvers[phase]
        assert cold is not main and cold.ocp is main.ocp
        for name in ("hess_lag", "jac_fg"):
            assert cold._options[name] is main._options[name]
        assert cold._nlp_function is main._nlp_function
        # each keeps its own sqpmethod (and so its own qpOASES memory) and its iteration limit
        assert cold.solver is not main.solver
        assert cold._options["max_iter"] > main._options["max_iter"]


def test_the_cold_rti_solvers_share_the_linearisation_not_the_qp():
    nmpc = Nmpc(NmpcSettings(solver="sqp-rti", jit=False))
    for phase, main in nmpc.solvers.items():
        cold = nmpc.cold_solvers[phase]
        assert cold.linearize is main.linearize
        assert cold.qp is not main.qp and cold.iterations > main.iterations


def test_a_shared_solver_solves_as_its_own_and_leaves_the_main_solvers_hot_start_alone(ssp):
    """The cold solver's solves are those of a solver with functions of its own, bit for bit,
    and they do not move the main solver's hot start (its result is that of a lone solver)."""
    P = flat_parameters()
    guess = ssp.initial_guess(MID_STANCE, MID_STANCE_RATE, P)
    lone_main = SqpMethod(ssp, 15).solve(P, guess)
    lone_cold = SqpMethod(ssp, 20)
    lone_first = lone_cold.solve(P, guess)
    lone_second = lone_cold.solve(P, ssp.shifted(lone_first.w))

    main = SqpMethod(ssp, 15)
    cold = SqpMethod(ssp, 20, like=main)
    first = cold.solve(P, guess)
    second = cold.solve(P, ssp.shifted(first.w))
    np.testing.assert_array_equal(first.w, lone_first.w)
    np.testing.assert_array_equal(second.w, lone_second.w)
    np.testing.assert_array_equal(main.solve(P, guess).w, lone_main.w)


def test_like_must_be_a_solver_of_the_same_kind_and_ocp(ssp):
    other = PhaseOcp(NmpcSettings(jit=False), SINGLE_SUPPORT)
    with pytest.raises(ValueError, match="same OCP"):
        SqpMethod(ssp, 20, like=SqpMethod(other, 15))
    with pytest.raises(ValueError, match="same OCP"):
        RealTimeIteration(other, 3, like=SqpMethod(other, 15))


def _jac_fg(ocp: PhaseOcp) -> ca.Function:
    grad = ca.gradient(ocp.f, ocp.w)
    jac = ca.jacobian(ocp.g, ocp.w)
    return ca.Function("nlp_jac_fg", [ocp.w, ocp.P], [ocp.f, grad, ocp.g, jac], ["x", "p"],
                       ["f", "grad_f_x", "g", "jac_g_x"])


def test_the_cache_key_changes_with_a_setting_and_not_without_one(ssp):
    key = codegen.cache_key(_jac_fg(ssp))
    assert codegen.cache_key(_jac_fg(PhaseOcp(NmpcSettings(), SINGLE_SUPPORT))) == key
    # a weight: only a constant of the generated code changes
    assert codegen.cache_key(_jac_fg(PhaseOcp(NmpcSettings(Q=101.0), SINGLE_SUPPORT))) != key
    assert codegen.cache_key(_jac_fg(PhaseOcp(NmpcSettings(Np=6), SINGLE_SUPPORT))) != key


def test_the_cache_key_changes_with_the_last_bit_of_a_constant_a_name_and_the_flags(
        monkeypatch):
    x = ca.SX.sym("x")
    key = codegen.cache_key(ca.Function("key_probe", [x], [x * x + 1.0]))
    assert codegen.cache_key(ca.Function("key_probe", [x], [x * x + 1.0])) == key
    assert codegen.cache_key(ca.Function("key_probe", [x],
                                         [x * x + np.nextafter(1.0, 2.0)])) != key
    assert codegen.cache_key(ca.Function("key_probe", [x], [x * x - 1.0])) != key
    assert codegen.cache_key(ca.Function("key_probe2", [x], [x * x + 1.0])) != key
    monkeypatch.setattr(codegen, "FLAGS", ("-O2", "-fPIC", "-shared"))
    assert codegen.cache_key(ca.Function("key_probe", [x], [x * x + 1.0])) != key
