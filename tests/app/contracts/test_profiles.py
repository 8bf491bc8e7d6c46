"""The profiles' step tables as the controller must hold them."""
from __future__ import annotations

import pytest

from app.contracts.profiles import PROFILES, Profile, quick


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_every_program_label_is_one_the_controller_can_store(name):
    label = PROFILES[name].program
    assert 1 <= len(label) <= 8 and label.isalnum()


def test_a_label_the_controller_could_not_store_is_refused():
    with pytest.raises(ValueError, match="'gyrdesign' is not 1-8 letters and digits"):
        Profile("gyrdesign", "gyrdesign", "rate", False, quick)
