"""`biped-cosim validate`'s hybrid_step_back: the hand and Drake plants through a step back."""

from biped_cosim.validation.hybrid import compare_step_back


def test_hand_and_drake_plants_agree_through_a_step_back():
    result = compare_step_back()
    assert result.details["landed"], result.details["events_hand"]
    assert result.passed, result.details
    assert result.error < 1e-9
