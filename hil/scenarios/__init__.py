"""Scenarios: what to run. The shipped ones are the TOML files of this folder, found by name
(``escooter-sil run --scenario push_recovery``); ``campaigns/`` holds the campaign matrices.

- ``schema``: every key a scenario may have, its type, range, unit and default;
- ``scenario``: ``Scenario``, one validated scenario, and what the boards are built from;
- ``files``: reading a TOML file, the shipped scenarios by name.
"""

from hil.errors import ScenarioError
from hil.scenarios.files import SHIPPED, default, load, parse, scenario_path, shipped_file, shipped_names
from hil.scenarios.scenario import Scenario
from hil.scenarios.schema import BOARD_NAMES, SCHEMA, SECTIONS_AS_ARRAY

__all__ = ["BOARD_NAMES", "SCHEMA", "SECTIONS_AS_ARRAY", "SHIPPED", "Scenario", "ScenarioError",
           "default", "load", "parse", "scenario_path", "shipped_file", "shipped_names"]
