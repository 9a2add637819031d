"""The `bevmod` command."""
