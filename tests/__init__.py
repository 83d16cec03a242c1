"""The test suite: one folder per package of src/attnplan/, helpers in support/ (on the path, see pyproject.toml)."""
