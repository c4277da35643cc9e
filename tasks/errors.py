"""Errors of the task package."""


class TaskError(Exception):
    """Base class of task errors."""


class UnknownTaskError(TaskError, KeyError):
    """No task is registered under this id."""

    def __str__(self) -> str:
        return str(self.args[0])


class TaskCheckError(TaskError):
    """A task does not satisfy the task contract; the message says which part and how to fix it."""
