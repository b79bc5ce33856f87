# pre-commit install   (then every commit runs the lint that .ci/run checks)
# mypy is configured in pyproject.toml (`mypy`) but not yet enforced: it still reports errors.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check
        language: system
        types: [python]
