"""Motion data tests."""
