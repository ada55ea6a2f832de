"""Small, runnable examples of extending the harness (each one is run by tests/test_examples.py)."""
