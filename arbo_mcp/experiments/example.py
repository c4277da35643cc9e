"""The commented example spec `arbo experiment init` writes."""

EXAMPLE = """\
# An arbo experiment: every arm searches every task once per seed; each search is one `arbo run`.
#
#   arbo experiment run experiment.toml          # runs into experiments/<name>/; again to resume
#   arbo experiment status experiments/backbones # the table of runs, at any time
#   arbo report experiments/backbones            # report.md, report.html and the PNGs in report/
#
# Reference: docs/experiments.md.

name = "backbones"        # the experiment's folder under --experiments-dir (default experiments/)
task = "reacher"          # or: tasks = ["reacher", "pusher"]
seeds = [0, 1, 2]         # every arm runs every task once per seed (the seed of `arbo run --seed`)
# Once a run has finished, its incumbent is retrained on each of these seeds (`arbo validate`), none of
# them a search seed: the report's headline is that validated score, not the search's optimistic best.
validate_seeds = [10, 11, 12, 13, 14]

# The arm the ablation table measures the other arms' losses against (default: the first arm).
full_method = "minimax"

# Defaults for every arm: any option of `arbo run`, under its own name with underscores.
profile = "standard"      # each candidate's training budget
budget = 40               # samples: trained candidates per run
n_max = 4                 # candidates per round; also what --parallel's default reckons with
n0 = 5                    # opening explore rounds
round_timeout = 1800.0    # seconds per agent run

# Two backbones behind the built-in OpenAI-compatible loop (any Chat Completions endpoint, e.g. a
# local vLLM or SGLang server), both sampling at temperature 0.7.
[arms.minimax]
agent = "openai"
model = "MiniMaxAI/MiniMax-M2"
base_url = "http://127.0.0.1:8001/v1"
api_key_env = "MINIMAX_API_KEY"    # the variable holding the key; the key is never written down
agent_arg = ["--temperature", "0.7"]

[arms.qwen]
agent = "openai"
model = "Qwen/Qwen3-Coder-30B-A3B-Instruct"
base_url = "http://127.0.0.1:8002/v1"
api_key_env = "QWEN_API_KEY"
agent_arg = ["--temperature", "0.7"]

# Claude Code, launched per round with the arbo server of its run and nothing else.
[arms.claude]
agent = "claude"
agent_env = ["ANTHROPIC_API_KEY"]

# Ablations of the full method (minimax): no belief file, and no exploit rounds.
[arms.no-belief]
agent = "openai"
model = "MiniMaxAI/MiniMax-M2"
base_url = "http://127.0.0.1:8001/v1"
api_key_env = "MINIMAX_API_KEY"
agent_arg = ["--temperature", "0.7"]
history = "no-belief"

[arms.explore-only]
agent = "openai"
model = "MiniMaxAI/MiniMax-M2"
base_url = "http://127.0.0.1:8001/v1"
api_key_env = "MINIMAX_API_KEY"
agent_arg = ["--temperature", "0.7"]
schedule = "explore-only"

# The IID control: minimax with the method's prompts, shown nothing of any earlier round (no score, no
# incumbent, no history tool; every round starts from the bootstrap commit alone), so each round is an
# independent draw. Whether the feedback loop helps at all is this arm against minimax.
[arms.iid]
agent = "openai"
model = "MiniMaxAI/MiniMax-M2"
base_url = "http://127.0.0.1:8001/v1"
api_key_env = "MINIMAX_API_KEY"
agent_arg = ["--temperature", "0.7"]
history = "none"

# One stock coding agent with the same task, budget and tools, and no framework around it.
[arms.codex-bare]
agent = "codex"
agent_env = ["OPENAI_API_KEY"]
schedule = "none"
"""
