"""The trusted oracle: train a candidate reward in a sandbox, score it with the task's fixed metric.

This root is the oracle's core: one candidate (`evaluate(job)`), its job, result, cache and stopping
rules. Where a round's candidates train, and the batch over them, is the layer above:
`oracle.executors` (`evaluate_batch`, `make_executor`, `LocalExecutor`) imports this core, and the core
never imports it.
"""

from oracle.cache import ResultCache
from oracle.errors import CandidateFailure, FailureKind, OracleError
from oracle.evaluation import evaluate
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
    "FailureKind",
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
    "fully_trained_curves",
    "namespaces_available",
    "normalised_code",
]
