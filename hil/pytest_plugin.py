"""The pytest plugin of escooter-sil (entry point ``pytest11``): the ``sil`` fixture.

    def test_rides_out_sensor_loss(sil):
        result = sil.run("rest_10s", faults=["drop message=PLANT_SENSORS p=0.1"])
        assert not result.fell

``sil.run`` is ``hil.api.run`` with each run in the test's own tmp folder (kept by pytest
for the last runs, so a failing test's bus.log, states.csv and faults.log can be looked at).

pytest loads this module in every run of the environment it is installed in, so it imports
nothing of the emulator: that happens when a test first asks for ``sil``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from hil.api import Session


@pytest.fixture
def sil(tmp_path) -> Session:
    """Lockstep runs of escooter-sil with fault rules, written under the test's tmp_path."""
    from hil.api import Session

    return Session(tmp_path)
