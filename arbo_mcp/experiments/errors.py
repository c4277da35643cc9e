"""Errors of the experiment layer: the spec, the runner and the report."""

from __future__ import annotations


class ExperimentError(Exception):
    """Base class of experiment errors; the message says what to do next."""


class SpecError(ExperimentError):
    """The experiment spec cannot be read, names an unknown key, or gives an option a bad value."""


class ExperimentBusyError(ExperimentError):
    """Another `arbo experiment run` is driving the same experiment directory."""


class ReportError(ExperimentError):
    """The report's inputs are missing or are not run directories."""


class ClusterError(ExperimentError):
    """The Ray cluster the experiment should train on cannot be reached or has no CPUs."""
