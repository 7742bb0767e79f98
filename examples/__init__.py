"""Worked examples that use the library from outside it (run from the project root)."""
