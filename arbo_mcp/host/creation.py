"""A new run's directory, made once by `arbo run` before its first round.

```
runs/<run-id>/  the owner's alone (0700): no other local user reaches a file an agent leaves inside
  run.toml      the frozen options (read-only); `Host` reads them back on every start
  host/         private (0700): the run's key, TASK.md as rendered (each round's prompt is built from
                this copy), the cache, policies and logs; the journal and the log come later
  workspace/    the git repo the agent sees, at its bootstrap commit: env.py, TASK.md
                (and the empty observations mirror, when the run's history shows the agent the log)
```

Nothing here is written again: a resume opens what this made. Nothing else of the host needs to enter
the run directory as another user: the oracle's reward worker (run as `nobody` where it can be) gets
the candidate's code by value, in a home of its own outside the run.
"""

from __future__ import annotations

import os
from pathlib import Path

import tasks
from arbo_mcp.host.key import create_key
from arbo_mcp.host.runconfig import RunConfig, write_run_toml
from arbo_mcp.shared.atomic import write_atomic
from arbo_mcp.workspace import ObservationLog, RunLayout, init_workspace
from arbo_mcp.workspace.task_facts import TaskFacts, write_task_facts
from arbo_mcp.workspace.task_prompt import render_task_prompt


def create_run(runs_dir: Path, config: RunConfig) -> RunLayout:
    """Make `runs_dir/<run_id>/`: frozen run.toml, the workspace's bootstrap commit, private host/."""
    layout = RunLayout(Path(runs_dir) / config.run_id)
    task = tasks.make(config.task)
    task.spec.profile(config.profile)
    layout.root.parent.mkdir(parents=True, exist_ok=True)
    layout.root.mkdir(exist_ok=False)
    # A setuid program an agent leaves in the workspace is cleared when its run ends (proposing.py);
    # until then, no other user can reach it.
    os.chmod(layout.root, 0o700)
    for folder in (layout.host, layout.cache, layout.policies, layout.logs):
        folder.mkdir(parents=True, exist_ok=True)
    os.chmod(layout.host, 0o700)
    create_key(layout.key)
    write_run_toml(layout.run_toml, config)
    facts = task.spec.agent_facts(config.profile)
    prompt = _task_prompt(facts, config)
    write_atomic(layout.task_prompt, prompt.encode(), mode=0o400)
    init_workspace(layout, tasks.env_file(task).read_text(), prompt)
    # What the server checks candidates against (state fields) without importing the task.
    write_task_facts(layout.task_facts, facts)
    if config.variant.mirror:
        ObservationLog(layout.observations).mirror_to(layout.mirror)
    return layout


def task_prompt(layout: RunLayout, config: RunConfig, task: tasks.Task) -> str:
    """TASK.md as the host rendered it: its own copy in `host/`, or for a run made before the host kept
    one, rendered again from the task's spec and run.toml. Never the workspace's copy, which is the
    agent's (a link to the key, a FIFO)."""
    if layout.task_prompt.is_file():
        return layout.task_prompt.read_text()
    return _task_prompt(task.spec.agent_facts(config.profile), config)


def _task_prompt(facts: TaskFacts, config: RunConfig) -> str:
    # TASK.md: the task, how its rewards are trained, its reward contract and metric, the run's budget.
    return render_task_prompt(
        facts,
        n_max=config.n_max,
        max_samples=config.budget,
        max_attempts=config.max_attempts,
        variant=config.variant,
    )
