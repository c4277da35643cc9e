"""Trusted: experiments over many runs (spec, runner, status) and the report that compares their arms.

An experiment is arms x tasks x seeds, each run a real `arbo run` host; the report reads only the hosts'
observation logs and the kept results of the tasks' shipped rewards. See docs/experiments.md.
"""

from arbo_mcp.experiments.errors import (
    ClusterError,
    ExperimentBusyError,
    ExperimentError,
    ReportError,
    SpecError,
)
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.spec import ARM_KEYS, ExperimentSpec, PlannedRun, load_spec, parse_spec

__all__ = [
    "ARM_KEYS",
    "ClusterError",
    "ExperimentBusyError",
    "ExperimentError",
    "ExperimentLayout",
    "ExperimentSpec",
    "PlannedRun",
    "ReportError",
    "SpecError",
    "load_spec",
    "parse_spec",
]
