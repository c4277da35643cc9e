"""Classical black-box search over a reward program: log-normal scaling of its constants and switching
its terms on and off. Pure and seeded: the same program, seed and round give the same candidates."""

from __future__ import annotations

import ast
import random
from dataclasses import dataclass

from clients.scripted.program import Program, ProgramError, code_sha, copy_program, parse_program, switch_term


@dataclass(frozen=True)
class Breadth:
    """How far one candidate moves from its base program."""

    sigma: float
    """Standard deviation of the log of each constant's scale factor."""
    constant_share: float
    """Chance that a given constant is scaled."""
    switch_chance: float
    """Chance that a given term is switched (off if on, on if off)."""
    max_switches: int
    """Most terms switched in one candidate."""


BROAD = Breadth(sigma=0.8, constant_share=1.0, switch_chance=0.3, max_switches=99)
"""Explore rounds: every constant moves far, several terms may switch."""

NARROW = Breadth(sigma=0.15, constant_share=0.5, switch_chance=0.15, max_switches=1)
"""Exploit rounds: some constants move a little, at most one term switches."""


@dataclass(frozen=True)
class Candidate:
    """One proposed program and what distinguishes it from its base."""

    code: str
    changes: tuple[str, ...]
    hypothesis: str


def round_rng(seed: int, round_number: int) -> random.Random:
    """The generator of one round: reproducible from the run's seed and the round number."""
    return random.Random(f"arbo-scripted:{seed}:{round_number}")


def propose(
    code: str, n: int, rng: random.Random, breadth: Breadth, avoid: frozenset[str] = frozenset()
) -> list[Candidate]:
    """Up to `n` distinct mutations of `code`, none whose code hash is in `avoid` or is `code`'s own."""
    base = parse_program(code)
    if not base.terms and not base.constants():
        raise ProgramError("the program has neither named terms nor numeric constants to vary")
    seen = set(avoid) | {code_sha(code), code_sha(base.source())}
    found: list[Candidate] = []
    for _ in range(50 * n):
        if len(found) == n:
            break
        candidate = mutate(base, rng, breadth)
        sha = code_sha(candidate.code)
        if sha not in seen:
            seen.add(sha)
            found.append(candidate)
    return found


def mutate(base: Program, rng: random.Random, breadth: Breadth) -> Candidate:
    """One mutation of `base` (left unchanged): some terms switched, some constants scaled."""
    program = copy_program(base)
    changes = _switch_terms(program, rng, breadth)
    changes += _scale_constants(program, rng, breadth, force=not changes)
    return Candidate(program.source(), tuple(c for c, _ in changes), "; ".join(h for _, h in changes))


def _switch_terms(program: Program, rng: random.Random, breadth: Breadth) -> list[tuple[str, str]]:
    changes: list[tuple[str, str]] = []
    for term in program.terms:
        if len(changes) < breadth.max_switches and rng.random() < breadth.switch_chance:
            on = not term.enabled
            others_on = any(t.enabled for t in program.terms if t is not term)
            if not on and not others_on:
                continue  # a program with every term off pays nothing
            switch_term(term, on)
            if on:
                changes.append((f"{term.name} on", f"brings `{term.name}` back to see whether it adds"))
            else:
                changes.append(
                    (
                        f"{term.name} off",
                        f"drops `{term.name}` (kept at 0 in the terms) to test whether the goal is "
                        "reached without it",
                    )
                )
    return changes


def _scale_constants(
    program: Program, rng: random.Random, breadth: Breadth, force: bool
) -> list[tuple[str, str]]:
    constants = program.constants()
    if not constants:
        return []
    chosen = [c for c in constants if rng.random() < breadth.constant_share]
    if not chosen and force:
        chosen = [rng.choice(constants)]
    negative = _negated(program.tree)
    weights = {id(_weight_constant(t.site.value)): t.name for t in program.terms}
    changes = []
    for constant in chosen:
        factor = rng.lognormvariate(0.0, breadth.sigma)
        old = constant.value
        constant.value = float(f"{old * factor:.4g}")
        sign = -1.0 if id(constant) in negative else 1.0
        shown = f"{sign * old:g} -> {sign * constant.value:g}"
        term = weights.get(id(constant))
        if term is not None:
            way = "so it weighs more in the total" if factor > 1 else "so it pulls less against the rest"
            changes.append((f"{term} weight {shown}", f"scales `{term}` x{factor:.2f} {way}"))
        else:
            where = program.term_of(constant)
            place = f"in `{where}`" if where else f"at line {getattr(constant, 'lineno', '?')}"
            changes.append(
                (f"constant {place} {shown}", f"moves a constant {place} x{factor:.2f} to probe its effect")
            )
    return changes


def _weight_constant(value: ast.expr) -> ast.Constant | None:
    if isinstance(value, ast.BinOp) and isinstance(value.left, ast.Constant) and value.left.value == 0.0:
        value = value.right  # a switched-off term keeps its weight inside
    if not isinstance(value, ast.BinOp) or not isinstance(value.op, ast.Mult):
        return None
    side = value.left
    if isinstance(side, ast.UnaryOp) and isinstance(side.op, ast.USub):
        side = side.operand
    return side if isinstance(side, ast.Constant) else None


def _negated(tree: ast.AST) -> set[int]:
    return {
        id(node.operand)
        for node in ast.walk(tree)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub)
    }
