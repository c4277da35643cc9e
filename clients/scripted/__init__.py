"""The offline proposer: a real MCP client that proposes one round by classical black-box search over
the reference reward (log-normal scaling of its constants, its terms switched on and off)."""

from clients.scripted.errors import NoSeedProgram, NothingToPropose, ProposerError, ToolRefused
from clients.scripted.program import Program, ProgramError, Term, code_sha, parse_program, switch_term
from clients.scripted.round import Options, Outcome, propose_round
from clients.scripted.search import BROAD, NARROW, Breadth, Candidate, mutate, propose, round_rng
from clients.scripted.seed import SeedProgram, find_seed_program, programs_in_markdown

__all__ = [
    "BROAD",
    "NARROW",
    "Breadth",
    "Candidate",
    "NoSeedProgram",
    "NothingToPropose",
    "Options",
    "Outcome",
    "Program",
    "ProgramError",
    "ProposerError",
    "SeedProgram",
    "Term",
    "ToolRefused",
    "code_sha",
    "find_seed_program",
    "mutate",
    "parse_program",
    "programs_in_markdown",
    "propose",
    "propose_round",
    "round_rng",
    "switch_term",
]
