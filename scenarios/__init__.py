"""Scripted surgical motion: scenarios as data and pure generators, their metrics, plots and recordings.

Pure: no zenoh, no hardware. `load_scenario(name_or_file)` gives a `Scenario`, a function of
time; `controller.scenario_runner` streams one to a controller and hands back a `RunRecord`.
"""

from wristctl.scenarios.loader import ScenarioError, builtin_names, load_scenario
from wristctl.scenarios.metrics import RunRecord, compute, summary_markdown
from wristctl.scenarios.scenario import Operator, Scenario, Span

__all__ = [
    "Operator",
    "RunRecord",
    "Scenario",
    "ScenarioError",
    "Span",
    "builtin_names",
    "compute",
    "load_scenario",
    "summary_markdown",
]
