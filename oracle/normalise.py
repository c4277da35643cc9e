"""The dedupe key of a candidate: a hash of its code with comments and formatting removed."""

from __future__ import annotations

import ast
import hashlib


def normalised_code(code: str) -> str:
    """The code as the AST sees it: comments, blank lines and formatting do not count."""
    try:
        return ast.unparse(ast.parse(code))
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return "\n".join(line.rstrip() for line in code.strip().splitlines())


def code_sha(code: str) -> str:
    return hashlib.sha256(normalised_code(code).encode()).hexdigest()
