"""Finished studies: each one measured a choice the project made; docs/experiments.md has its write-up and command."""
