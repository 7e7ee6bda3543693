"""``cjik tasks [--json]``: the shipped tasks (``tasks/*.toml``), one line each: the name
``cjik run`` takes and the task's description. Each file's head (name, description,
``[robot]``, ``[insertion]``) is read and checked, which needs the core alone (a robot
computer lists the tasks its bridge can run)."""

from __future__ import annotations

import argparse

NAME = "tasks"
HELP = "list the shipped tasks (name and description)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--json", action="store_true", help="print a JSON list of {name, description, path}"
    )


def execute(args: argparse.Namespace) -> int:
    from cjik.experiments.jsonio import dumps
    from cjik.experiments.taskhead import load_task_head, shipped_tasks

    rows = []
    for name in shipped_tasks():
        task = load_task_head(name)
        rows.append({"name": name, "description": task.description, "path": str(task.path)})
    if args.json:
        print(dumps(rows))
    else:
        width = max((len(r["name"]) for r in rows), default=0)
        for r in rows:
            print(f"{r['name']:<{width}}  {r['description']}".rstrip())
    return 0
