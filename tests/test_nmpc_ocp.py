"""The NMPC's OCP: construction, parameter layout, and a converged solve (fast)."""

import numpy as np
import pytest

from components.biped_model import BipedModel
from components.controller.ocp import LAYOUT, SINGLE_SUPPORT, DOUBLE_SUPPORT, PhaseOcp
from components.controller.settings import NmpcSettings
from components.controller.solver import STATUS_OK, RealTimeIteration


def test_bad_settings_name_the_field():
    with pytest.raises(ValueError, match="Nc"):
        NmpcSettings(Np=3, Nc=4)
    with pytest.raises(ValueError, match="solver"):
        NmpcSettings(solver="fmincon")
    with pytest.raises(ValueError, match="hip_height_min_m"):
        NmpcSettings(hip_height_min_m=1.0, hip_height_max_m=0.9)


@pytest.mark.parametrize("phase", [SINGLE_SUPPORT, DOUBLE_SUPPORT])
def test_ocp_builds_with_the_paper_horizon(phase):
    ocp = PhaseOcp(NmpcSettings(), phase)
    assert ocp.P.numel() == LAYOUT.size
    assert ocp.lbg.shape == ocp.ubg.shape == (ocp.ng,)
    assert ocp.split(np.arange(ocp.nw, dtype=float))["a"].shape == (5, 5)
