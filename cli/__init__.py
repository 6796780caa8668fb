"""Command-line interface (typer): argument parsing only, one library call per command."""
