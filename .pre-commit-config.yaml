# pre-commit install — runs the checks tests/test_codebase.py runs, with the ruff of this environment
# (`pip install -e ".[test]"`), so nothing is fetched from the network.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: system
        types: [python]
