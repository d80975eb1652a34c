# pre-commit install, then every commit runs the checks of `make lint` on the files it changes.
# The ruff version is the one constraints.txt pins (tests/test_repository.py checks that they agree).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.5"]
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: python
        additional_dependencies: ["ruff==0.17.5"]
        types_or: [python, pyi]
