"""A reward program as the search sees it: its named terms, where each is computed, and its constants.

Pure functions over source text (only `ast`): nothing here imports or runs the program.

A program is first put in canonical form: every entry of the terms dict that `compute_reward` returns
is a name bound by one assignment in the function body (an inline entry is hoisted into
`<name>_term = ...`, and the same expression in the total is replaced by that name), and every such
assignment starts with a numeric weight (`1.0 * (...)` is added where none is). Scaling or zeroing that
assignment then changes the term in the total and in the dict alike, so the dict's names never change.
"""

from __future__ import annotations

import ast
import copy
import hashlib
from dataclasses import dataclass

REWARD_FUNCTION = "compute_reward"


class ProgramError(ValueError):
    """The code is not a reward program this search can work on."""


@dataclass
class Term:
    """One named term of the returned dict and the assignment that computes it."""

    name: str
    site: ast.Assign

    @property
    def enabled(self) -> bool:
        return not _is_switched_off(self.site.value)


@dataclass
class Program:
    """A parsed, canonical reward program."""

    tree: ast.Module
    terms: list[Term]

    def constants(self) -> list[ast.Constant]:
        """The nonzero float constants the search may scale: none in an index or in a switched-off term."""
        skip: set[int] = set()
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Subscript):
                skip.update(id(inner) for inner in ast.walk(node.slice))
            elif _is_switched_off(node):
                skip.update(id(inner) for inner in ast.walk(node))  # a term at 0 ignores its constants
        return [
            node
            for node in ast.walk(self.tree)
            if isinstance(node, ast.Constant)
            and type(node.value) is float
            and node.value != 0.0
            and id(node) not in skip
        ]

    def term_of(self, node: ast.AST) -> str | None:
        """The name of the term whose assignment holds `node`, if any."""
        for term in self.terms:
            if any(inner is node for inner in ast.walk(term.site.value)):
                return term.name
        return None

    def source(self) -> str:
        return ast.unparse(ast.fix_missing_locations(self.tree)) + "\n"


def parse_program(code: str) -> Program:
    """`code` in canonical form (see the module docstring); raises ProgramError if it has no reward."""
    try:
        tree = ast.parse(code)
    except SyntaxError as error:
        raise ProgramError(f"not valid Python (line {error.lineno}: {error.msg})") from None
    functions = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == REWARD_FUNCTION]
    if not functions:
        raise ProgramError(f"no top-level function {REWARD_FUNCTION}(state, action)")
    function = functions[-1]
    found = _returned_terms(function)
    terms = [] if found is None else _term_sites(function, *found)
    return Program(tree, terms)


def copy_program(program: Program) -> Program:
    """A deep copy whose terms point into the copied tree."""
    return parse_program(program.source())


def switch_term(term: Term, on: bool) -> None:
    """Turn a term on or off in place: off multiplies its assignment by 0.0, on removes that factor."""
    if on and not term.enabled:
        term.site.value = term.site.value.right
    elif not on and term.enabled:
        term.site.value = ast.BinOp(left=ast.Constant(0.0), op=ast.Mult(), right=term.site.value)


def code_sha(code: str) -> str:
    """The dedupe key the oracle uses: a hash of the code as the AST sees it."""
    try:
        normal = ast.unparse(ast.parse(code))
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        normal = "\n".join(line.rstrip() for line in code.strip().splitlines())
    return hashlib.sha256(normal.encode()).hexdigest()


def _is_switched_off(node: ast.AST) -> bool:
    return (
        isinstance(node, ast.BinOp)
        and isinstance(node.op, ast.Mult)
        and isinstance(node.left, ast.Constant)
        and type(node.left.value) is float
        and node.left.value == 0.0
    )


def _returned_terms(function: ast.FunctionDef) -> tuple[ast.stmt, ast.Return, ast.Dict] | None:
    """The last top-level `return total, {...}`, the statement holding its dict literal, and the dict."""
    returns = [s for s in function.body if isinstance(s, ast.Return)]
    if not returns or not isinstance(returns[-1].value, ast.Tuple) or len(returns[-1].value.elts) != 2:
        return None
    ret = returns[-1]
    terms = ret.value.elts[1]
    holder: ast.stmt = ret
    if isinstance(terms, ast.Name):
        before = function.body[: function.body.index(ret)]
        bound = [s for s in before if _assigns(s, terms.id) and isinstance(s.value, ast.Dict)]
        if not bound:
            return None
        holder, terms = bound[-1], bound[-1].value
    if not isinstance(terms, ast.Dict) or not all(
        isinstance(k, ast.Constant) and isinstance(k.value, str) for k in terms.keys
    ):
        return None
    return holder, ret, terms


def _assigns(statement: ast.stmt, name: str) -> bool:
    return (
        isinstance(statement, ast.Assign)
        and len(statement.targets) == 1
        and isinstance(statement.targets[0], ast.Name)
        and statement.targets[0].id == name
    )


def _term_sites(function: ast.FunctionDef, holder: ast.stmt, ret: ast.Return, terms: ast.Dict) -> list[Term]:
    taken = {n.id for n in ast.walk(function) if isinstance(n, ast.Name)}
    found: list[Term] = []
    for index, (key, value) in enumerate(zip(terms.keys, terms.values, strict=True)):
        name = key.value
        position = function.body.index(holder)
        bound = [s for s in function.body[:position] if isinstance(value, ast.Name) and _assigns(s, value.id)]
        if bound:
            site = bound[-1]
        else:
            variable = _fresh(f"{name}_term" if name.isidentifier() else "term", taken)
            site = ast.Assign(targets=[ast.Name(variable, ast.Store())], value=value)
            function.body.insert(position, site)
            terms.values[index] = ast.Name(variable, ast.Load())
            ret.value.elts[0] = _replace_equal(ret.value.elts[0], value, variable)
        if not _is_switched_off(site.value) and not _has_weight(site.value):
            site.value = ast.BinOp(left=ast.Constant(1.0), op=ast.Mult(), right=site.value)
        found.append(Term(name, site))
    return found


def _has_weight(node: ast.AST) -> bool:
    if not isinstance(node, ast.BinOp) or not isinstance(node.op, ast.Mult):
        return False
    side = node.left
    if isinstance(side, ast.UnaryOp) and isinstance(side.op, ast.USub):
        side = side.operand
    return isinstance(side, ast.Constant) and type(side.value) in (int, float)


def _fresh(base: str, taken: set[str]) -> str:
    name, suffix = base, 2
    while name in taken:
        name, suffix = f"{base}_{suffix}", suffix + 1
    taken.add(name)
    return name


def _replace_equal(expression: ast.expr, target: ast.expr, variable: str) -> ast.expr:
    wanted = ast.dump(target)

    class Replace(ast.NodeTransformer):
        def visit(self, node: ast.AST) -> ast.AST:
            if isinstance(node, ast.expr) and ast.dump(node) == wanted:
                return ast.Name(variable, ast.Load())
            return super().visit(node)

    return Replace().visit(copy.deepcopy(expression))
