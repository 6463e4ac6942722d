# Local hooks only: the same ruff and mypy that .ci/run uses (no network fetch of hook repos).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: python3 -m ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: python3 -m ruff format
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: python3 -m mypy
        language: system
        pass_filenames: false
        types: [python]
