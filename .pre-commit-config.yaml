# pre-commit install   (then every commit runs the lint, the formatter and the type check that .ci/run checks)
# Both hooks run the tools of the active environment (pip install -e ".[test]"). mypy checks the
# whole package (its configuration in pyproject.toml), not the staged files alone.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types: [python]
      - id: mypy
        name: mypy gsc_torch
        entry: mypy gsc_torch
        language: system
        types: [python]
        files: ^gsc_torch/
        pass_filenames: false
