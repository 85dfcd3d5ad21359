"""The pytest plugin of escooter-sil (entry point ``pytest11``): the ``sil`` fixture.

    def test_rides_out_sensor_loss(sil):
        result = sil.run("rest_10s", faults=["drop message=PLANT_SENSORS p=0.1"])
        assert not result.fell

``sil.run`` is ``hil.api.run`` with each run in the test's own tmp folder (kept by pytest
for the last runs, so a failing test's bus.log, states.csv and faults.log can be looked at).
"""

from __future__ import annotations

import pytest

from hil.api import Session


@pytest.fixture
def sil(tmp_path) -> Session:
    """Lockstep runs of escooter-sil with fault rules, written under the test's tmp_path."""
    return Session(tmp_path)
