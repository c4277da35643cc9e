"""Errors of the trusted host that stop a run with a message for the user (never a traceback)."""

from __future__ import annotations


class HostError(Exception):
    """Base class: the run cannot go on as asked; the message says why and what to do."""


class UntrustedRecordError(HostError):
    """A line of the journal or the observation log was not written by this run's host."""


class HostKeyError(HostError):
    """The run's key (`host/key`) is missing or unreadable, so nothing it signed can be checked."""


class RunTomlError(HostError):
    """A run's `run.toml` is missing, is not TOML, or does not describe a run."""
