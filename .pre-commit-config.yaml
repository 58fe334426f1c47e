# pre-commit install  (then these run on every commit; .ci/run runs the same checks on the whole tree)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8  # the ruff pinned in pyproject.toml's dev extra
    hooks:
      - id: ruff-check
      - id: ruff-format
  - repo: local
    hooks:
      # mypy and lint-imports look at the whole package, not only the files staged:
      # they run from the environment (pip install -e '.[dev]'), once per commit.
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
      - id: lint-imports
        name: import layers (lint-imports)
        entry: lint-imports
        language: system
        types: [python]
        pass_filenames: false
