"""The trusted oracle: train a candidate reward in a sandbox, score it with the task's fixed metric."""

from oracle.cache import ResultCache
from oracle.errors import CandidateFailure, FailureKind, OracleError
from oracle.evaluation import evaluate
from oracle.executors import Executor, LocalExecutor, evaluate_batch, make_executor
from oracle.gates import STOP_RULES, Pruning, StopRule, fully_trained_curves
from oracle.job import CandidateJob, Progress
from oracle.normalise import code_sha, normalised_code
from oracle.results import CandidateError, CandidateResult, Series
from oracle.sandbox import SandboxLimits, namespaces_available
from oracle.stopping import StopRules

__all__ = [
    "STOP_RULES",
    "CandidateError",
    "CandidateFailure",
    "CandidateJob",
    "CandidateResult",
    "Executor",
    "FailureKind",
    "LocalExecutor",
    "OracleError",
    "Progress",
    "Pruning",
    "ResultCache",
    "SandboxLimits",
    "Series",
    "StopRule",
    "StopRules",
    "code_sha",
    "evaluate",
    "evaluate_batch",
    "fully_trained_curves",
    "make_executor",
    "namespaces_available",
    "normalised_code",
]
