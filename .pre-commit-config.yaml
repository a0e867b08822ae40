# pre-commit install: lint the staged Python files before each commit (ruff, as scripts/test.sh
# runs it; the rules are in pyproject.toml). A local hook: no hook repository to clone, the pinned
# ruff comes from the package index like the project's own dependencies.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check --fix
        entry: ruff check --fix
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        types: [python]
