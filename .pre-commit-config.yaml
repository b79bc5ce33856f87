# pre-commit install   (then every commit runs what .ci/run checks)
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check
        language: system
        types: [python]
      - id: mypy
        name: mypy gsc_torch
        entry: mypy
        language: system
        pass_filenames: false
        types: [python]
